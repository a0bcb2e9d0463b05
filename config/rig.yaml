# The real rig: the ground station's nodes flying the hexarotor (PX4 on a Pixhawk 4) and its
# 3-DOF arm (XM430 servos on an OpenCR) under OptiTrack, with the gains of the paper's
# Section V (experiments) and the obstacle of Example 2. No twin section: the hardware is real.
# ROS parameter file: one section per node; `/**/` lets the graph run under any namespace.
# Lists of entries (obstacles, joints) use `names:` plus one mapping per entry.
# Every key here is a declared parameter of its node (test/test_launch_and_config.py checks it);
# keys left out take the defaults listed in doc/parameters.md.

# Motion capture: OptiTrack Motive streaming VRPN, received by vrpn_mocap
# (geometry_msgs/PoseStamped on /vrpn_mocap/<rigid body>/pose, remapped to mocap/pose by
# launch/rig.launch.py), filtered into odometry in the world frame (ENU) and body frame (FLU).
/**/mocap:
  ros__parameters:
    filter:
      # Motive's default streaming "Up Axis: Y"; the rigid body was created with the vehicle
      # level and its nose along Motive +x (see aerial_manip_ros/core/mocap_filter.py)
      transform: {frame: motive_y_up, yaw_offset_rad: 0.0, offset_m: [0.0, 0.0, 0.0]}
      position_std_m: 0.001     # OptiTrack: about 1 mm and 0.5° on a calibrated volume
      attitude_std_rad: 0.0087
      accel_noise_m_s2_rtHz: 1.0
      angular_accel_noise_rad_s2_rtHz: 20.0
      gate_m: 0.2
      stale_after_s: 0.1
      frozen_after_s: 0.1       # the same pose bit for bit this long: a frozen stream, stale
    expected_rate_hz: 120.0     # Motive's frame rate: diagnostics WARN 20 % off it

# NSB reference generator (eq. 10): the end-effector mission of Example 2 (take-off, C path)
# with obstacle avoidance, into the UAV and arm references.
/**/reference:
  ros__parameters:
    rate_hz: 100.0
    marker_rate_hz: 2.0         # RViz only: static obstacles, paths that grow 5 points/s
    ee_reference:               # the mission of config/scenarios/example2_oa.yaml, case with_oa
      source: scenario
      scenario_file: scenarios/example2_oa.yaml
      case: with_oa
    nsb:
      lambda_task: [0.05, 0.05, 0.1]  # Section V: λ = diag{0.05, 0.05, 0.1}
      null_space_rate_rad_s: 0.5  # as in twin.yaml: gentler arm motion for the OA push
      subtasks:
        obstacle_avoidance:     # Example 2: k_sub = 1, obstacle at [0.5, 0, 1.5], R = 0.9, r = 0.6
          gain: 1.0
          obstacles:
            names: [post]
            post: {center_m: [0.5, 0.0, 1.5], activation_distance_m: 0.9, safety_distance_m: 0.6}
    stow:                       # the arm for landing (flight_state stowing/landing/pilot): folded
      joints_rad: [0.0, 0.5, 1.0]  # forward over the skids, as it stands on the ground
      duration_s: 1.5

# UAV position loop (eqs. 15-19, 22) at 200 Hz, attitude + thrust setpoints to PX4 over MAVLink.
/**/uav_controller:
  ros__parameters:
    rate_hz: 200.0
    # SCHED_FIFO for the 200 Hz loop and the MAVLink sender: give the user an rtprio limit
    # (e.g. `@realtime - rtprio 60` in /etc/security/limits.d/); refused -> a warning only
    realtime_priority: 50
    odometry_timeout_s: 0.3     # odometry older than this in flight: PX4 AUTO.LAND (a 0.2 s
                                # MOCAP dropout rides through on the prediction p + v·age)
    arm_max_odometry_age_s: 0.05
    reference_timeout_s: 0.1
    # Tuned, not Section V's k1 = k2 = 1, γ_Fq = 0.01: flown on PX4 (SITL, SIH) with true-pose
    # feedback those held 9-24 cm steady offsets from PX4's 1-3° attitude bias; the sweep of
    # doc/benchmarks.md (Section V scenario, 2° roll bias, PX4's inner loop: EE RMSE 6.9 cm
    # at k = 1, γ_Fq = 0.01; 1.0 cm with these; 0.7 cm at k = 3, less margin for latency)
    # and the twin graph flown with them (EE RMSE 0.9-1.0 cm, UAV 2.4 cm, against 1.2 and
    # 5.6 cm with Section V's; config/twin.yaml keeps Section V's gains: the committed
    # regression bag is theirs, and the bag evaluator loses track of the faster F̂_q) back it.
    controller:                 # γ_m = 0.1, m̂(0) = 3.1 as in Section V
      k1: [2.0, 2.0, 2.0]
      k2: [2.0, 2.0, 2.0]
      gamma_m: 0.1
      gamma_Fq: [1.0, 1.0, 0.0]
      m_hat0_kg: 3.1
    link:
      # Pixhawk 4 TELEM2 (PX4: MAV_1_CONFIG = TELEM 2, MAV_1_MODE = Onboard,
      # SER_TEL2_BAUD = 921600) through a 3.3 V USB-UART adapter on the ground station side.
      # Not the Pixhawk's USB port (/dev/ttyACM*): PX4 means TELEM2 for an offboard link, USB
      # for QGroundControl on the bench, and /dev/ttyACM0 here is the OpenCR. The ttyUSB number
      # follows the order of enumeration: a /dev/serial/by-id/... name of the adapter is safer.
      url: /dev/ttyUSB0:921600
      # MAVLink 2 signing: 32 random bytes (head -c 32 /dev/urandom), owned by the ground
      # station's user, mode 0600, in a 0700 directory (the signing timestamp is kept beside it,
      # mavlink_signing.key.timestamp); the same key installed on PX4 once (SETUP_SIGNING).
      signing_key_file: /etc/aerial_manip_ros/mavlink_signing.key
      autopilot_system_id: 1    # PX4's MAV_SYS_ID: only this autopilot is obeyed
      autopilot_component_id: 1

# Arm loop (eqs. 23-25) on the XM430 bus at 100 Hz: one sync read + one sync write per cycle.
/**/arm_controller:
  ros__parameters:
    rate_hz: 100.0
    reference_timeout_s: 0.1
    # The paper's Section V gives no arm gains: these are the ones tuned on the bus emulator
    # (the twin, config/twin.yaml; stiffer than Section IV's k9 = k10 = 1, see doc/derivation.md).
    controller:
      k9: [4.0, 3.0, 3.0]
      k10: [4.0, 3.0, 3.0]
      gamma_N: 20.0
      gamma_I_eta: 1.0
    bus:                        # OpenCR in usb_to_dxl mode, DYNAMIXEL Protocol 2.0
      port: /dev/ttyACM0
      baud: 1000000
      bus_watchdog_ms: 100      # a servo stops 100 ms after the last instruction packet
      reply_timeout_ms: 5.0
      joints:
        names: [joint1, joint2, joint3]
        joint1: {servo_id: 1, limits_rad: [-3.1416, 3.1416], zero_offset_ticks: 2048, direction: 1}
        joint2: {servo_id: 2, limits_rad: [-0.7, 2.2], zero_offset_ticks: 2048, direction: 1}
        joint3: {servo_id: 3, limits_rad: [-2.2, 2.2], zero_offset_ticks: 2048, direction: 1}
