<?xml version="1.0"?>
<!--
  Unimation PUMA 560, six revolute joints, with the dynamic parameters of
    B. Armstrong, O. Khatib and J. Burdick, "The explicit dynamic model and inertial parameters
    of the PUMA 560 arm", Proc. IEEE ICRA 1986, pp. 510-518,
  as tabulated (standard Denavit-Hartenberg kinematics, link inertias, motor inertias, gear
  ratios and friction) by P. Corke's Robotics Toolbox for MATLAB, mdl_puma560.m ("params of
  8/95"), from which every number below is taken; the comments name the entry.

  Frames. Corke's link i is given in its standard DH frame i, T(i-1, i) = Rz(q_i) Tz(d_i)
  Tx(a_i) Rx(alpha_i). The URDF frame of link i is DH frame i-1 turned by q_i about its z
  axis, so joint i sits at the constant part of link i-1, Tz(d) Tx(a) Rx(alpha) = origin
  xyz = (a, 0, d), rpy = (alpha, 0, 0), and turns about z. Link 0 is the base, z up: gravity
  acts along -z. With joint 1 (waist) at rest the shoulder, elbow and (with joint 4 at 0)
  wrist pitch move in a vertical plane.

  Drive train, referred to the joint (Corke's Jm, G, B, Tc are motor-side): rotor inertia
  Jm G^2 (give it as [model] armature: URDF has no field for it), viscous friction B G^2
  (<dynamics damping>), Coulomb friction mean(|Tc+|, |Tc-|) |G| (<dynamics friction>; the
  model's Coulomb friction is symmetric, Corke's differs by direction).
  The URDF format requires effort and velocity limits; mdl_puma560 has none, dlqg does not
  read them (its bounds are [trajectory] u_max), so they are 0 (unknown).
-->
<robot name="puma560">
  <link name="link0"/>
  <!-- link 1: m = 0.0 kg, r = [0, 0, 0] m, I = [0, 0.35, 0] kg m^2 (Corke, link 1) -->
  <!-- Corke gives m1 = 0 and I1 = [0, 0.35, 0]: only the inertia about the joint-1 axis (y1)
       enters the dynamics, the centre of mass being on that axis. Here m1 = 1 kg and
       Ixx = Izz = 0.35 / 2 (a flat plate) make the inertia positive definite without changing
       the joint-space dynamics. -->
  <link name="link1">
    <inertial>
      <!-- centre of mass: (a1, 0, d1) + Rx(alpha1) r1; axes of the DH frame 1 -->
      <origin xyz="0.0 0.0 0.0" rpy="1.5707963267948966 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.175" ixy="0" ixz="0" iyy="0.35" iyz="0" izz="0.175"/>
    </inertial>
  </link>
  <!-- joint 1: Jm = 0.0002 kg m^2, G = -62.6111, B = 0.00148 N m s/rad, Tc = [0.395, -0.435] N m (motor side; Corke, link 1);
       damping = B G^2, friction = mean(|Tc|) |G| (link side), qlim = [-160, 160] deg -->
  <joint name="waist" type="revolute">
    <parent link="link0"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.792526803191" upper="2.792526803191" effort="0" velocity="0"/>
    <dynamics damping="5.801821767951" friction="25.9836065"/>
  </joint>
  <!-- link 2: m = 17.4 kg, r = [-0.3638, 0.006, 0.2275] m, I = [0.13, 0.524, 0.539] kg m^2 (Corke, link 2) -->
  <link name="link2">
    <inertial>
      <!-- centre of mass: (a2, 0, d2) + Rx(alpha2) r2; axes of the DH frame 2 -->
      <origin xyz="0.068 0.006 0.2275" rpy="0 0 0"/>
      <mass value="17.4"/>
      <inertia ixx="0.13" ixy="0" ixz="0" iyy="0.524" iyz="0" izz="0.539"/>
    </inertial>
  </link>
  <!-- joint 2: Jm = 0.0002 kg m^2, G = 107.815, B = 0.000817 N m s/rad, Tc = [0.126, -0.071] N m (motor side; Corke, link 2);
       damping = B G^2, friction = mean(|Tc|) |G| (link side), qlim = [-45, 225] deg -->
  <joint name="shoulder" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <!-- DH constants of link 1: a = 0, d = 0, alpha = 1.5707963267948966 -->
    <origin xyz="0.0 0 0.0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.785398163397" upper="3.926990816987" effort="0" velocity="0"/>
    <dynamics damping="9.496868641825" friction="10.6197775"/>
  </joint>
  <!-- link 3: m = 4.8 kg, r = [-0.0203, -0.0141, 0.07] m, I = [0.066, 0.086, 0.0125] kg m^2 (Corke, link 3) -->
  <link name="link3">
    <inertial>
      <!-- centre of mass: (a3, 0, d3) + Rx(alpha3) r3; axes of the DH frame 3 -->
      <origin xyz="0.0 0.07 0.16415" rpy="-1.5707963267948966 0 0"/>
      <mass value="4.8"/>
      <inertia ixx="0.066" ixy="0" ixz="0" iyy="0.086" iyz="0" izz="0.0125"/>
    </inertial>
  </link>
  <!-- joint 3: Jm = 0.0002 kg m^2, G = -53.7063, B = 0.00138 N m s/rad, Tc = [0.132, -0.105] N m (motor side; Corke, link 3);
       damping = B G^2, friction = mean(|Tc|) |G| (link side), qlim = [-225, 45] deg -->
  <joint name="elbow" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <!-- DH constants of link 2: a = 0.4318, d = 0, alpha = 0 -->
    <origin xyz="0.4318 0 0.0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.926990816987" upper="0.785398163397" effort="0" velocity="0"/>
    <dynamics damping="3.980425990372" friction="6.36419655"/>
  </joint>
  <!-- link 4: m = 0.82 kg, r = [0, 0.019, 0] m, I = [0.0018, 0.0013, 0.0018] kg m^2 (Corke, link 4) -->
  <link name="link4">
    <inertial>
      <!-- centre of mass: (a4, 0, d4) + Rx(alpha4) r4; axes of the DH frame 4 -->
      <origin xyz="0.0 0.0 0.4508" rpy="1.5707963267948966 0 0"/>
      <mass value="0.82"/>
      <inertia ixx="0.0018" ixy="0" ixz="0" iyy="0.0013" iyz="0" izz="0.0018"/>
    </inertial>
  </link>
  <!-- joint 4: Jm = 3.3e-05 kg m^2, G = 76.0364, B = 7.12e-05 N m s/rad, Tc = [0.0112, -0.0169] N m (motor side; Corke, link 4);
       damping = B G^2, friction = mean(|Tc|) |G| (link side), qlim = [-110, 170] deg -->
  <joint name="forearm_roll" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <!-- DH constants of link 3: a = 0.0203, d = 0.15005, alpha = -1.5707963267948966 -->
    <origin xyz="0.0203 0 0.15005" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.919862177194" upper="2.96705972839" effort="0" velocity="0"/>
    <dynamics damping="0.411645229697" friction="1.06831142"/>
  </joint>
  <!-- link 5: m = 0.34 kg, r = [0, 0, 0] m, I = [0.0003, 0.0004, 0.0003] kg m^2 (Corke, link 5) -->
  <link name="link5">
    <inertial>
      <!-- centre of mass: (a5, 0, d5) + Rx(alpha5) r5; axes of the DH frame 5 -->
      <origin xyz="0.0 0.0 0.0" rpy="-1.5707963267948966 0 0"/>
      <mass value="0.34"/>
      <inertia ixx="0.0003" ixy="0" ixz="0" iyy="0.0004" iyz="0" izz="0.0003"/>
    </inertial>
  </link>
  <!-- joint 5: Jm = 3.3e-05 kg m^2, G = 71.923, B = 8.26e-05 N m s/rad, Tc = [0.00926, -0.0145] N m (motor side; Corke, link 5);
       damping = B G^2, friction = mean(|Tc|) |G| (link side), qlim = [-100, 100] deg -->
  <joint name="wrist_pitch" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <!-- DH constants of link 4: a = 0, d = 0.4318, alpha = 1.5707963267948966 -->
    <origin xyz="0.0 0 0.4318" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.745329251994" upper="1.745329251994" effort="0" velocity="0"/>
    <dynamics damping="0.427283020935" friction="0.85444524"/>
  </joint>
  <!-- link 6: m = 0.09 kg, r = [0, 0, 0.032] m, I = [0.00015, 0.00015, 4e-05] kg m^2 (Corke, link 6) -->
  <link name="link6">
    <inertial>
      <!-- centre of mass: (a6, 0, d6) + Rx(alpha6) r6; axes of the DH frame 6 -->
      <origin xyz="0.0 0.0 0.032" rpy="0 0 0"/>
      <mass value="0.09"/>
      <inertia ixx="0.00015" ixy="0" ixz="0" iyy="0.00015" iyz="0" izz="4e-05"/>
    </inertial>
  </link>
  <!-- joint 6: Jm = 3.3e-05 kg m^2, G = 76.686, B = 3.67e-05 N m s/rad, Tc = [0.00396, -0.0105] N m (motor side; Corke, link 6);
       damping = B G^2, friction = mean(|Tc|) |G| (link side), qlim = [-266, 266] deg -->
  <joint name="flange_roll" type="revolute">
    <parent link="link5"/>
    <child link="link6"/>
    <!-- DH constants of link 5: a = 0, d = 0, alpha = -1.5707963267948966 -->
    <origin xyz="0.0 0 0.0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-4.642575810305" upper="4.642575810305" effort="0" velocity="0"/>
    <dynamics damping="0.215823253273" friction="0.55443978"/>
  </joint>
  <!-- the tool flange: DH frame 6 (a6 = d6 = alpha6 = 0) -->
  <link name="tool0"/>
  <joint name="flange" type="fixed">
    <parent link="link6"/>
    <child link="tool0"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
</robot>
