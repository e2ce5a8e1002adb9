<?xml version="1.0"?>
<!--
  The URDF robot of the docs' tutorial (docs/plugins.md, "A robot from a URDF"): a planar arm of two
  uniform rods, 1 m and 1 kg each, turning about z in the horizontal plane (gravity does no work).
  Each rod's inertia about its centre is m·L²/12 = 1/12 kg·m² about y and z. The frame "tip" is the
  end of the second rod. Torque limits 10 N·m; the position limits are required by the format only.
-->
<robot name="two_link">
  <link name="world"/>
  <link name="upper">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="0.08333333333333333" iyz="0" izz="0.08333333333333333"/>
    </inertial>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="world"/>
    <child link="upper"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1e6" upper="1e6" effort="10" velocity="1e6"/>
  </joint>
  <link name="lower">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="0.08333333333333333" iyz="0" izz="0.08333333333333333"/>
    </inertial>
  </link>
  <joint name="elbow" type="revolute">
    <parent link="upper"/>
    <child link="lower"/>
    <origin xyz="1 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1e6" upper="1e6" effort="10" velocity="1e6"/>
  </joint>
  <link name="tip"/>
  <joint name="tip_mount" type="fixed">
    <parent link="lower"/>
    <child link="tip"/>
    <origin xyz="1 0 0" rpy="0 0 0"/>
  </joint>
</robot>
