<!--
  Dobot CR5 6R arm with a two-finger parallel gripper, for mjx-grasp.

  Kinematic chain: Dobot's public CR5 URDF, dobot_description/urdf/cr5_robot.urdf in the
  Dobot-Arm/TCP-IP-ROS-6AXis repository (joint origins parent -> child, metres / radians,
  every joint revolute about its local z):
    joint1 xyz (0, 0, 0.147)        rpy (0, 0, 0)
    joint2 xyz (0, 0, 0)            rpy (pi/2, pi/2, 0)   -> quat 1 1 1 -1
    joint3 xyz (-0.427, 0, 0)       rpy (0, 0, 0)
    joint4 xyz (-0.357, 0, 0.141)   rpy (0, 0, -pi/2)     -> quat 1 0 0 -1
    joint5 xyz (0, -0.116, 0)       rpy (pi/2, 0, 0)      -> quat 1 1 0 0
    joint6 xyz (0, 0.105, 0)        rpy (-pi/2, 0, 0)     -> quat 1 -1 0 0
  These equal Dobot's DH table d1 = 0.147, a2 = -0.427, a3 = -0.357, d4 = 0.141, d5 = 0.116,
  d6 = 0.105. (The URDF rounds pi/2 to 1.5708; we use exact quaternions, normalised by MuJoCo.)
  Joint limits and speed from the CR5 datasheet: +-360 deg, elbow +-160 deg, 180 deg/s.
  Link masses and centres of mass: the URDF's inertial values scaled by 2 so the arm weighs
  about 25 kg like the real one (the URDF's total is 12.4 kg).
  Collision geometry: capsules along the links, sized like the real tubes (no vendor meshes).

  Contact classes (the scene generator turns them into contype/conaffinity bits per arm):
    proximal: shoulder / upper arm;  distal: forearm, wrist, palm;  finger: the two fingers.
  mjx_grasp/kinematics.py holds the same numbers for the independent reference and the IK.
-->
<mujoco model="cr5">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <default class="cr5">
      <joint axis="0 0 1" armature="0.1" damping="2" range="-6.28319 6.28319"/>
      <position kp="16000" dampratio="1" forcerange="-150 150"/>
      <geom type="capsule" contype="0" conaffinity="0" density="0" rgba="0.85 0.85 0.88 1"/>
      <default class="visual">
        <geom contype="0" conaffinity="0" group="1" rgba="0.2 0.2 0.22 1"/>
      </default>
      <default class="proximal">
        <geom group="3"/>
      </default>
      <default class="distal">
        <geom group="3"/>
      </default>
      <default class="finger">
        <geom type="box" group="3" friction="1.2 0.02 0.001" solref="0.004 1" solimp="0.95 0.99 0.001"
              rgba="0.15 0.15 0.15 1"/>
        <joint type="slide" axis="0 1 0" range="0 0.07" armature="0.01" damping="20"/>
        <position kp="2000" dampratio="1" forcerange="-60 60" ctrlrange="0 0.07"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="base" childclass="cr5">
      <inertial pos="0 0.0038 0.029" mass="1.82" diaginertia="0.0029 0.0027 0.0043"/>
      <geom name="base_visual" class="visual" type="cylinder" size="0.075 0.07" pos="0 0 0.07"/>
      <body name="link1" gravcomp="1" pos="0 0 0.147">
        <inertial pos="0 -0.0033 -0.0077" mass="3.22" diaginertia="0.0058 0.0056 0.0066"/>
        <joint name="joint1"/>
        <geom name="link1_visual" class="visual" type="cylinder" size="0.065 0.06" pos="0 0 -0.02"/>
        <body name="link2" gravcomp="1" quat="1 1 1 -1">
          <inertial pos="-0.2135 0 0.1425" mass="11.04" diaginertia="0.0172 0.0551 0.0566"/>
          <joint name="joint2"/>
          <geom name="shoulder" class="proximal" fromto="0 0 -0.02 0 0 0.16" size="0.065"/>
          <geom name="upper_arm" class="proximal" fromto="0 0 0.14 -0.427 0 0.14" size="0.055"/>
          <body name="link3" gravcomp="1" pos="-0.427 0 0">
            <inertial pos="-0.1523 0 0.0227" mass="5.71" diaginertia="0.0065 0.0186 0.0191"/>
            <joint name="joint3" range="-2.79 2.79"/>
            <geom name="elbow" class="visual" type="cylinder" fromto="0 0 0 0 0 0.2" size="0.055"/>
            <geom name="forearm" class="distal" fromto="0 0 0.02 -0.357 0 0.02" size="0.045"/>
            <body name="link4" gravcomp="1" pos="-0.357 0 0.141" quat="1 0 0 -1">
              <inertial pos="0 -0.0021 -0.0016" mass="1.34" diaginertia="0.0013 0.0013 0.0013"/>
              <joint name="joint4"/>
              <geom name="wrist1" class="distal" fromto="0 0 -0.12 0 0 0.04" size="0.045"/>
              <body name="link5" gravcomp="1" pos="0 -0.116 0" quat="1 1 0 0">
                <inertial pos="0 -0.0046 -0.0013" mass="1.45" diaginertia="0.0015 0.0014 0.0014"/>
                <joint name="joint5"/>
                <geom name="wrist2" class="distal" fromto="0 0 -0.04 0 0 0.04" size="0.045"/>
                <body name="link6" gravcomp="1" pos="0 0.105 0" quat="1 -1 0 0">
                  <inertial pos="0 0 0.03" mass="1.0" diaginertia="0.0012 0.0012 0.0006"/>
                  <joint name="joint6"/>
                  <geom name="flange_visual" class="visual" type="cylinder" size="0.045 0.01" pos="0 0 -0.005"/>
                  <!-- palm: the gripper housing from the flange to the finger roots -->
                  <geom name="palm" class="distal" type="capsule" fromto="0 0 0.0 0 0 0.05" size="0.045"/>
                  <geom name="palm_visual" class="visual" type="box" size="0.03 0.085 0.012" pos="0 0 0.056"/>
                  <body name="finger_left" gravcomp="1" pos="0 0 0.06">
                    <inertial pos="0 0.008 0.04" mass="0.1" diaginertia="0.00006 0.00006 0.00001"/>
                    <joint name="finger_left" class="finger"/>
                    <geom name="finger_left" class="finger" size="0.012 0.008 0.04" pos="0 0.008 0.04"/>
                  </body>
                  <body name="finger_right" gravcomp="1" pos="0 0 0.06">
                    <inertial pos="0 -0.008 0.04" mass="0.1" diaginertia="0.00006 0.00006 0.00001"/>
                    <joint name="finger_right" class="finger" axis="0 -1 0"/>
                    <geom name="finger_right" class="finger" size="0.012 0.008 0.04" pos="0 -0.008 0.04"/>
                  </body>
                  <!-- tool centre point: between the fingertip pads, 0.12 m beyond the flange -->
                  <site name="tcp" pos="0 0 0.12" size="0.006" rgba="1 0.2 0.2 1"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <!-- the fingers slide past each other's housing; adjacent links never touch -->
    <exclude body1="finger_left" body2="finger_right"/>
  </contact>

  <equality>
    <!-- the fingers move as one, like a parallel gripper's linkage: a held object cannot push
         the fingers sideways out of the grip -->
    <joint name="finger_coupling" joint1="finger_left" joint2="finger_right" polycoef="0 1 0 0 0" solref="0.005 1"/>
  </equality>

  <actuator>
    <position name="joint1" class="cr5" joint="joint1" ctrlrange="-6.28319 6.28319"/>
    <position name="joint2" class="cr5" joint="joint2" ctrlrange="-6.28319 6.28319"/>
    <position name="joint3" class="cr5" joint="joint3" ctrlrange="-2.79 2.79"/>
    <position name="joint4" class="cr5" joint="joint4" ctrlrange="-6.28319 6.28319" forcerange="-28 28" kp="6000"/>
    <position name="joint5" class="cr5" joint="joint5" ctrlrange="-6.28319 6.28319" forcerange="-28 28" kp="6000"/>
    <position name="joint6" class="cr5" joint="joint6" ctrlrange="-6.28319 6.28319" forcerange="-28 28" kp="6000"/>
    <position name="finger_left" class="finger" joint="finger_left"/>
    <position name="finger_right" class="finger" joint="finger_right"/>
  </actuator>
</mujoco>
