<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>adaptive_tracker</name>
  <version>0.1.0</version>
  <description>
    Task-space adaptive tracking control for robot arms with uncertain kinematics:
    a ROS-free core (kinematics, paths, adaptive law, filters, offline simulation)
    and thin rclpy controller and plant nodes.
  </description>
  <maintainer email="dev@example.com">adaptive_tracker developers</maintainer>
  <license>Apache-2.0</license>

  <!-- ament_python is the build type (export below), not a package: setuptools builds it -->
  <buildtool_depend>python3-setuptools</buildtool_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- MCAP recordings: rosdistro's key mcap-ros2-support (pip) pulls mcap in as well -->
  <exec_depend>mcap-ros2-support</exec_depend>
  <!-- the physics plant (core/physics.py): MuJoCo from pip -->
  <exec_depend>python3-mujoco-pip</exec_depend>
  <!-- URDF robot descriptions (core/urdf.py): yourdfpy from pip, lxml for the strict
       well-formedness check before it. Every key here resolves against rosdistro
       (test_package_layout.py::test_every_dependency_resolves_against_rosdistro). -->
  <exec_depend>python3-yourdfpy-pip</exec_depend>
  <exec_depend>python3-lxml</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>ament_index_python</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <!-- the independent engine that checks the URDF chains (test_robots.py) -->
  <test_depend>python3-mujoco-pip</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
