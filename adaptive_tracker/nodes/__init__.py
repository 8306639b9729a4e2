"""The rclpy nodes (controller, kinematic plant), message conversions and node support."""
