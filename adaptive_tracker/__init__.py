"""Task-space adaptive tracking control with a ROS-free core and thin rclpy nodes."""
