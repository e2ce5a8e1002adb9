<?xml version="1.0"?>
<!-- A 1 kg point mass moving in the horizontal x-y plane: two prismatic joints, gravity along z. -->
<robot name="point_mass">
  <link name="world"/>
  <link name="slider_x">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="1e-9"/>
      <inertia ixx="1e-12" ixy="0" ixz="0" iyy="1e-12" iyz="0" izz="1e-12"/>
    </inertial>
  </link>
  <link name="mass">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/>
    </inertial>
  </link>
  <joint name="x" type="prismatic">
    <parent link="world"/>
    <child link="slider_x"/>
    <axis xyz="1 0 0"/>
    <limit lower="-100" upper="100" effort="100" velocity="100"/>
  </joint>
  <joint name="y" type="prismatic">
    <parent link="slider_x"/>
    <child link="mass"/>
    <axis xyz="0 1 0"/>
    <limit lower="-100" upper="100" effort="100" velocity="100"/>
  </joint>
</robot>
