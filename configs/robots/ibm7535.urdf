<?xml version="1.0"?>
<!--
  IBM 7535 B 04 two-link arm: the worked example of Van Willigenburg's paper (eq. 35; the
  two-link equations of Asada and Slotine, eqs. 29-34). Both joint axes are vertical (z), so
  the arm moves in the horizontal plane and gravity (along -z) exerts no joint torque. The
  arm has no friction (eq. 34d, 34e neglected), so no <dynamics> elements.

  Numbers and where they come from (eq. 35):
    joint 2 at l1 = 0.4 m along link 1 (x axis of link 1 at theta1 = 0)
    link 1: inertia about the joint-1 axis I1' = m1 lc1^2 + I1 = 1.6 kg m^2, centre of mass
            on that axis (lc1 = 0: the paper's link 1 enters only through I1')
    link 2: m2 = 21 kg, centre of mass lc2 = 0.161 m along the link, I2 = 0.273 kg m^2 about it
  Not in the paper, chosen because the planar dynamics do not depend on them (any positive
  value gives the same joint accelerations): the mass of link 1 (1 kg, on the joint axis) and
  the inertias about the horizontal axes, set to half the vertical one (a flat plate, the
  smallest value the triangle inequality allows) so that every inertia is positive definite.
-->
<robot name="ibm7535">
  <link name="base"/>
  <link name="link1">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.8" ixy="0" ixz="0" iyy="0.8" iyz="0" izz="1.6"/>
    </inertial>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0.161 0 0" rpy="0 0 0"/>
      <mass value="21.0"/>
      <inertia ixx="0.1365" ixy="0" ixz="0" iyy="0.1365" iyz="0" izz="0.273"/>
    </inertial>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.2" upper="3.2" effort="25" velocity="10"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.4 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.2" upper="3.2" effort="9" velocity="10"/>
  </joint>
</robot>
