<?xml version="1.0"?>
<!--
  A planar arm of three uniform rods, 10 m and 0.5 kg each, moving in the horizontal x-y plane
  (every joint turns about z, so gravity does no work). The shoulder sits at (-7, 0); the frame
  "EE" is the tip of the last rod. Each rod's inertia is that of a thin uniform rod about its
  centre of mass, m·L²/12 about y and z. Torque limits: 200 N·m per joint. The joints turn freely
  (cacto does not enforce position limits; the URDF format needs some for a revolute joint).
-->
<robot name="manipulator_3dof">
  <link name="world"/>
  <link name="base"/>
  <joint name="base_mount" type="fixed">
    <parent link="world"/>
    <child link="base"/>
    <origin xyz="-7 0 0" rpy="0 0 0"/>
  </joint>

  <link name="upper_arm">
    <inertial>
      <origin xyz="5 0 0" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="4.166666666666667" iyz="0" izz="4.166666666666667"/>
    </inertial>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="base"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1e6" upper="1e6" effort="200" velocity="1e6"/>
  </joint>

  <link name="forearm">
    <inertial>
      <origin xyz="5 0 0" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="4.166666666666667" iyz="0" izz="4.166666666666667"/>
    </inertial>
  </link>
  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="10 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1e6" upper="1e6" effort="200" velocity="1e6"/>
  </joint>

  <link name="hand">
    <inertial>
      <origin xyz="5 0 0" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="4.166666666666667" iyz="0" izz="4.166666666666667"/>
    </inertial>
  </link>
  <joint name="wrist" type="revolute">
    <parent link="forearm"/>
    <child link="hand"/>
    <origin xyz="10 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1e6" upper="1e6" effort="200" velocity="1e6"/>
  </joint>

  <link name="EE"/>
  <joint name="tip" type="fixed">
    <parent link="hand"/>
    <child link="EE"/>
    <origin xyz="10 0 0" rpy="0 0 0"/>
  </joint>
</robot>
