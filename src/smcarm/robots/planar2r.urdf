<?xml version="1.0"?>
<!-- The planar two-link arm of the paper's Table 1 (smcarm).
     Both joints rotate about z; links lie along x. The arm moves in the x-y plane, which is the
     vertical plane: smcarm loads it with gravity along -y (robot.gravity = [0, -9.81, 0]), as the
     closed-form model does. Centre-of-mass distances lc1 = 0.193 m, lc2 = 0.154 m are measured
     from each link's joint; izz = I1, I2 are about each link's centre of mass. ixx and iyy do not
     enter planar motion about z; they are set equal to izz so that the inertia is physical
     (triangle inequality). -->
<robot name="planar2r">
  <link name="base"/>
  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="1000" velocity="100"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0.193 0 0" rpy="0 0 0"/>
      <mass value="11.941"/>
      <inertia ixx="0.1509015816" ixy="0" ixz="0" iyy="0.1509015816" iyz="0" izz="0.1509015816"/>
    </inertial>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="1000" velocity="100"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.154 0 0" rpy="0 0 0"/>
      <mass value="7.401"/>
      <inertia ixx="0.0780917067" ixy="0" ixz="0" iyy="0.0780917067" iyz="0" izz="0.0780917067"/>
    </inertial>
  </link>
  <joint name="tool_joint" type="fixed">
    <parent link="link2"/>
    <child link="tool"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tool"/>
</robot>
