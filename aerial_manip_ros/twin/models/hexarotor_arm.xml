<!--
  Aerial manipulator: ZD850 hexarotor (PX4) carrying a 3-DOF arm of Dynamixel XM430-W350-T servos.

  Frames: world ENU, z up. Body frame B (FLU) is the origin of body `base`, which is also its centre
  of mass. The arm hangs below the base: joint1 (yaw, +z_B) at [0, 0, -0.06] in B, then two pitch
  joints about -y (positive angles swing the arm forward, +x_B), links 0.13 m; at eta = 0 the `ee`
  site is at [0, 0, -0.45] in B.

  Actuation: `thrust` (N, along +z_B) and `torque_x/y/z` (N m, about the B axes) act at site
  `thrust`; a site transmission applies its gear as a force/torque expressed in the site frame,
  and the site frame is B. The rotor speeds and PX4's mixer are left out: the plant takes the
  body wrench. `joint1..3` are the servo torques (N m), limited to the XM430 stall torque at 12 V.

  Masses: base 2.7 kg, arm 0.5 kg (0.17 + 0.17 + 0.16). Each link is an XM430 (82 g,
  28.5 x 46.5 x 34 mm) at its distal joint (link3: at the gripper) plus a 3D-printed bar
  (0.13 x 0.03 x 0.02 m); the inertials below are computed from that model. Geoms carry
  no mass (inertiafromgeom="false"): every body has an explicit inertial. Body `payload`, at the
  `ee` site, is a point mass of 0 kg that the twin sets when the end-effector picks a payload up
  (TwinPlant.set_payload_mass).

  Collision: only the four feet collide, and only with the scene's floor (feet have contype 0,
  conaffinity 1; the floor has the default contype 1). Everything else is visual.

  No joint range limits: keeping the joints inside their limits is a controller subtask, and the
  plant must be free to leave them.
-->
<mujoco model="hexarotor_arm">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>

  <!--
    implicitfast: the joint damping is integrated implicitly, so the light links (armature
    0.005 kg m^2, damping 0.05 N m s/rad) stay stable at 1 kHz, for one model evaluation per step
    (RK4 needs four and treats damping explicitly).
  -->
  <option timestep="0.001" integrator="implicitfast"/>

  <default>
    <default class="hexarotor_arm">
      <joint type="hinge" armature="0.005" damping="0.05" frictionloss="0.02"/>
      <site group="5"/>
      <default class="visual">
        <geom group="2" contype="0" conaffinity="0" mass="0"/>
        <default class="frame">
          <geom material="carbon"/>
        </default>
        <default class="rotor">
          <geom type="cylinder" size="0.19 0.002" material="prop"/>
        </default>
        <default class="motor">
          <geom type="cylinder" size="0.025 0.02" material="metal"/>
        </default>
        <default class="leg">
          <geom type="capsule" size="0.008" material="carbon"/>
        </default>
        <default class="servo">
          <!-- XM430: 28.5 (x) x 34 (y, output shaft) x 46.5 (z) mm -->
          <geom type="box" size="0.01425 0.017 0.02325" material="servo"/>
        </default>
        <default class="bar">
          <geom type="box" size="0.015 0.01 0.065" pos="0 0 -0.065" material="print"/>
        </default>
      </default>
      <default class="foot">
        <geom type="sphere" size="0.015" group="3" contype="0" conaffinity="1" mass="0"
            material="rubber"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="carbon" rgba="0.1 0.1 0.1 1"/>
    <material name="metal" rgba="0.6 0.6 0.65 1"/>
    <material name="prop" rgba="0.2 0.2 0.2 0.3"/>
    <material name="servo" rgba="0.15 0.15 0.15 1"/>
    <material name="print" rgba="0.9 0.5 0.1 1"/>
    <material name="rubber" rgba="0.3 0.3 0.3 1"/>
    <material name="gripper" rgba="0.8 0.8 0.8 1"/>
  </asset>

  <worldbody>
    <body name="base" pos="0 0 1" childclass="hexarotor_arm">
      <freejoint name="base"/>
      <inertial pos="0 0 0" mass="2.7" diaginertia="0.045 0.045 0.08"/>
      <site name="thrust"/>
      <site name="imu"/>

      <geom name="hub" class="frame" type="cylinder" size="0.12 0.03"/>
      <geom name="battery" class="frame" type="box" size="0.08 0.05 0.03" pos="0 0 0.06"
          material="metal"/>
      <!-- six arms, Hexa X (PX4): rotors at 30 + 60 k deg, radius 0.425 m -->
      <geom name="arm_1" class="frame" type="capsule" size="0.012" fromto="0 0 0 0.36806 0.2125 0"/>
      <geom name="arm_2" class="frame" type="capsule" size="0.012" fromto="0 0 0 0 0.425 0"/>
      <geom name="arm_3" class="frame" type="capsule" size="0.012" fromto="0 0 0 -0.36806 0.2125 0"/>
      <geom name="arm_4" class="frame" type="capsule" size="0.012" fromto="0 0 0 -0.36806 -0.2125 0"/>
      <geom name="arm_5" class="frame" type="capsule" size="0.012" fromto="0 0 0 0 -0.425 0"/>
      <geom name="arm_6" class="frame" type="capsule" size="0.012" fromto="0 0 0 0.36806 -0.2125 0"/>
      <geom name="motor_1" class="motor" pos="0.36806 0.2125 0.02"/>
      <geom name="motor_2" class="motor" pos="0 0.425 0.02"/>
      <geom name="motor_3" class="motor" pos="-0.36806 0.2125 0.02"/>
      <geom name="motor_4" class="motor" pos="-0.36806 -0.2125 0.02"/>
      <geom name="motor_5" class="motor" pos="0 -0.425 0.02"/>
      <geom name="motor_6" class="motor" pos="0.36806 -0.2125 0.02"/>
      <geom name="rotor_1" class="rotor" pos="0.36806 0.2125 0.045"/>
      <geom name="rotor_2" class="rotor" pos="0 0.425 0.045"/>
      <geom name="rotor_3" class="rotor" pos="-0.36806 0.2125 0.045"/>
      <geom name="rotor_4" class="rotor" pos="-0.36806 -0.2125 0.045"/>
      <geom name="rotor_5" class="rotor" pos="0 -0.425 0.045"/>
      <geom name="rotor_6" class="rotor" pos="0.36806 -0.2125 0.045"/>

      <!-- landing gear: four legs down to feet whose centres are at z = -0.35 in B -->
      <geom name="leg_fl" class="leg" fromto="0.08 0.08 -0.03 0.2 0.2 -0.35"/>
      <geom name="leg_fr" class="leg" fromto="0.08 -0.08 -0.03 0.2 -0.2 -0.35"/>
      <geom name="leg_rl" class="leg" fromto="-0.08 0.08 -0.03 -0.2 0.2 -0.35"/>
      <geom name="leg_rr" class="leg" fromto="-0.08 -0.08 -0.03 -0.2 -0.2 -0.35"/>
      <geom name="foot_fl" class="foot" pos="0.2 0.2 -0.35"/>
      <geom name="foot_fr" class="foot" pos="0.2 -0.2 -0.35"/>
      <geom name="foot_rl" class="foot" pos="-0.2 0.2 -0.35"/>
      <geom name="foot_rr" class="foot" pos="-0.2 -0.2 -0.35"/>

      <!-- arm mount with the joint1 servo (its mass is part of the base) -->
      <geom name="mount" class="servo" pos="0 0 -0.035" euler="0 1.5708 0"/>

      <body name="link1" pos="0 0 -0.06">
        <joint name="joint1" axis="0 0 1"/>
        <inertial pos="0 0 -0.0964" mass="0.17" diaginertia="0.000329 0.00033 0.000023"/>
        <geom name="link1_bar" class="bar"/>
        <geom name="link1_servo" class="servo" pos="0 0 -0.13"/>

        <body name="link2" pos="0 0 -0.13">
          <joint name="joint2" axis="0 -1 0"/>
          <inertial pos="0 0 -0.0964" mass="0.17" diaginertia="0.000329 0.00033 0.000023"/>
          <geom name="link2_bar" class="bar"/>
          <geom name="link2_servo" class="servo" pos="0 0 -0.13"/>

          <body name="link3" pos="0 0 -0.13">
            <joint name="joint3" axis="0 -1 0"/>
            <inertial pos="0 0 -0.0983" mass="0.16" diaginertia="0.000304 0.000305 0.0000219"/>
            <geom name="link3_bar" class="bar"/>
            <geom name="gripper" class="visual" type="box" size="0.02 0.02 0.012" pos="0 0 -0.12"
                material="gripper"/>
            <site name="ee" pos="0 0 -0.13"/>
            <!-- a payload held at the end-effector: a point mass, 0 kg until the twin sets it -->
            <body name="payload" pos="0 0 -0.13">
              <inertial pos="0 0 0" mass="0" diaginertia="0 0 0"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <general name="thrust" site="thrust" gear="0 0 1 0 0 0" ctrlrange="0 80"/>
    <general name="torque_x" site="thrust" gear="0 0 0 1 0 0" ctrlrange="-5 5"/>
    <general name="torque_y" site="thrust" gear="0 0 0 0 1 0" ctrlrange="-5 5"/>
    <general name="torque_z" site="thrust" gear="0 0 0 0 0 1" ctrlrange="-5 5"/>
    <motor name="joint1" joint="joint1" gear="1" ctrlrange="-4.1 4.1"/>
    <motor name="joint2" joint="joint2" gear="1" ctrlrange="-4.1 4.1"/>
    <motor name="joint3" joint="joint3" gear="1" ctrlrange="-4.1 4.1"/>
  </actuator>

  <sensor>
    <framepos name="base_pos" objtype="site" objname="imu"/>
    <framequat name="base_quat" objtype="site" objname="imu"/>
    <framepos name="ee_pos" objtype="site" objname="ee"/>
    <jointpos name="joint1_pos" joint="joint1"/>
    <jointpos name="joint2_pos" joint="joint2"/>
    <jointpos name="joint3_pos" joint="joint3"/>
    <jointvel name="joint1_vel" joint="joint1"/>
    <jointvel name="joint2_vel" joint="joint2"/>
    <jointvel name="joint3_vel" joint="joint3"/>
  </sensor>

  <!--
    Both keyframes are equilibria, arm at eta = [0, 0.5, 1.0] (folded forward, clear of the floor).
    qpos: base position (m), base quaternion (w, x, y, z), eta (rad).
    ctrl: the joint torques hold the arm against gravity (joint2 0.32881, joint3 0.15391 N m).
    `ground`: resting on the feet (foot centres at z = -0.35 in B, radius 0.015), zero wrench.
    `hover`: thrust = weight, 3.2 kg x 9.81 m/s^2 = 31.392 N, and torque_y = -0.32881 N m
    cancels the moment of the arm's weight (0.5 kg, centre of mass 0.06703 m forward of B).
  -->
  <keyframe>
    <key name="ground" qpos="0 0 0.365 1 0 0 0 0 0.5 1.0" ctrl="0 0 0 0 0 0.32881 0.15391"/>
    <key name="hover" qpos="0 0 1 1 0 0 0 0 0.5 1.0" ctrl="31.392 0 -0.32881 0 0 0.32881 0.15391"/>
  </keyframe>
</mujoco>
