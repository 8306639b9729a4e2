<?xml version="1.0"?>
<!-- Generated from the DH description of ur5 by adaptive_tracker.core.urdf.dh_to_urdf; do not edit (test_robots.py checks it). -->
<robot name="ur5">
  <link name="base_link"/>
  <link name="ur5_link1"/>
  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="ur5_link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="0"/>
  </joint>
  <link name="ur5_link2"/>
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="ur5_link1"/>
    <child link="ur5_link2"/>
    <origin xyz="0 0 0.089159" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="0"/>
  </joint>
  <link name="ur5_link3"/>
  <joint name="elbow_joint" type="revolute">
    <parent link="ur5_link2"/>
    <child link="ur5_link3"/>
    <origin xyz="-0.425 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="0"/>
  </joint>
  <link name="ur5_link4"/>
  <joint name="wrist_1_joint" type="revolute">
    <parent link="ur5_link3"/>
    <child link="ur5_link4"/>
    <origin xyz="-0.39225 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="0"/>
  </joint>
  <link name="ur5_link5"/>
  <joint name="wrist_2_joint" type="revolute">
    <parent link="ur5_link4"/>
    <child link="ur5_link5"/>
    <origin xyz="0 0 0.10915" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="0"/>
  </joint>
  <link name="ur5_link6"/>
  <joint name="wrist_3_joint" type="revolute">
    <parent link="ur5_link5"/>
    <child link="ur5_link6"/>
    <origin xyz="0 0 0.09465" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="0"/>
  </joint>
  <link name="tool0"/>
  <joint name="ur5_tip_joint" type="fixed">
    <parent link="ur5_link6"/>
    <child link="tool0"/>
    <origin xyz="0 0 0.0823" rpy="0 0 0"/>
  </joint>
  <adaptive_tracker tool="true" q_ini="0.0 -1.9 1.9 -1.57 -1.57 0.0">
    <offset joint="shoulder_lift_joint" axis="z" name="d1"/>
    <offset joint="elbow_joint" axis="x" name="a2"/>
    <offset joint="wrist_1_joint" axis="x" name="a3"/>
    <offset joint="wrist_2_joint" axis="z" name="d4"/>
    <offset joint="wrist_3_joint" axis="z" name="d5"/>
    <offset joint="ur5_tip_joint" axis="z" name="d6"/>
  </adaptive_tracker>
</robot>
