# The rig's nodes against the MuJoCo twin on this machine: the paper's Example 2 (Section IV-B,
# obstacle avoidance with k_sub = 1): the Section IV NSB gains, the Section V (experiment) UAV
# gains. Everything stays on loopback.
# ROS parameter file: one section per node; `/**/` lets the graph run under any namespace.
# Lists of entries (obstacles, joints, servos) use `names:` plus one mapping per entry.

/**/twin:
  ros__parameters:
    physics_hz: 500.0           # 2 ms steps: half the CPU of 1 kHz, next to five other nodes
    dxl_port_link: /tmp/aerial_manip_ros/ttyDXL   # the arm bus pty, as /dev/ttyACM0 on the rig
    plant:
      start_position_m: [0.0, 0.0, 0.0]
      start_yaw_rad: 0.0
      initial_eta_rad: [0.0, 0.5, 1.0]
      on_ground: true
    mocap:                      # OptiTrack-like: 120 Hz, σ = 1 mm and 0.5°, 4 ms latency
      rate_hz: 120.0
      position_noise_m: 0.001
      attitude_noise_rad: 0.0087
      latency_s: 0.004
      dropout_probability: 0.0
    px4:                        # off PX4's (14540, 14550, 14580, 18570) and QGC's (14550)
      url: udpout:127.0.0.1:6550  # ports, and below DDS's (7400 and up)
    dxl:
      physics_loop_hz: 500.0
      serve_realtime_priority: 50   # the "servos" answer on time next to five busy processes
    servos:
      names: [joint1, joint2, joint3]
      joint1: {servo_id: 1, joint: 0, zero_offset_ticks: 2048, direction: 1}
      joint2: {servo_id: 2, joint: 1, zero_offset_ticks: 2048, direction: 1}
      joint3: {servo_id: 3, joint: 2, zero_offset_ticks: 2048, direction: 1}

/**/mocap:
  ros__parameters:
    filter:
      transform: {frame: enu}
      position_std_m: 0.001
      attitude_std_rad: 0.0087
      accel_noise_m_s2_rtHz: 1.0
      angular_accel_noise_rad_s2_rtHz: 20.0
      gate_m: 0.2
      stale_after_s: 0.1
      frozen_after_s: 0.25
    expected_rate_hz: 120.0

/**/reference:
  ros__parameters:
    rate_hz: 100.0
    marker_rate_hz: 2.0         # RViz only: static obstacles, paths that grow 5 points/s
    ee_reference:
      source: scenario
      scenario_file: scenarios/example2_oa.yaml
      case: with_oa
    nsb:
      lambda_task: [1.0, 1.0, 1.0]
      # the arm's null-space motion at most 0.5 rad/s (default 1): with 1 rad/s the OA push
      # swings η2 to within 0.2 rad of the bus safety limit in transients (measured)
      null_space_rate_rad_s: 0.5
      subtasks:
        obstacle_avoidance:
          gain: 1.0
          obstacles:
            names: [post]
            post: {center_m: [0.5, 0.0, 1.5], activation_distance_m: 0.9, safety_distance_m: 0.6}
    stow:                       # the arm for landing (flight_state stowing/landing/pilot): folded
      joints_rad: [0.0, 0.5, 1.0]  # forward over the skids, as it stands on the ground
      duration_s: 1.5

/**/uav_controller:
  ros__parameters:
    rate_hz: 200.0
    realtime_priority: 50       # SCHED_FIFO for the 200 Hz loop (a warning if not allowed)
    # the rig's 0.3 s / 0.05 s, relaxed: this shared machine stalls processes for 100 ms and
    # more, and a node that joins the graph mid-flight (a restart) stalls every publisher for up
    # to ~350 ms (measured; see README): with 0.3 s, 1 of 3 restarts of the reference in flight
    # ended in the odometry failsafe
    odometry_timeout_s: 0.5
    arm_max_odometry_age_s: 0.15
    reference_timeout_s: 0.3
    # Section V (the paper's experiment, the same structure as this graph: PX4 closes the
    # attitude loop, MOCAP latency): k1 = k2 = 1, γ_m = 0.1, γ_Fq = 0.01, m̂(0) = 3.1. Section
    # IV's γ_m = 1 is an integral gain of ≈ γ_m·g on the height error: with this graph's
    # 20-140 ms sample ages it drives m̂ into a 1 Hz limit cycle (2-5 kg, ±0.2 m in z).
    controller:
      k1: [1.0, 1.0, 1.0]
      k2: [1.0, 1.0, 1.0]
      gamma_m: 0.1
      gamma_Fq: [0.01, 0.01, 0.0]
      m_hat0_kg: 3.1
    link:
      url: udpin:127.0.0.1:6550   # the twin's PX4 (twin.px4.url)

/**/arm_controller:
  ros__parameters:
    rate_hz: 100.0
    reference_timeout_s: 0.3
    controller:                 # stiffer than Section IV's k9 = k10 = 1 (see doc/derivation.md)
      k9: [4.0, 3.0, 3.0]
      k10: [4.0, 3.0, 3.0]
      gamma_N: 20.0
      gamma_I_eta: 1.0
    bus:
      port: /tmp/aerial_manip_ros/ttyDXL
      baud: 1000000
      # the rig's 100 ms watchdog and 5 failed cycles, relaxed: on this shared machine the
      # twin's process (the "servos") stalls now and then for up to ~0.7 s, mostly at start-up
      bus_watchdog_ms: 1000
      max_consecutive_failures: 100
      joints:
        names: [joint1, joint2, joint3]
        joint1: {servo_id: 1, limits_rad: [-3.1416, 3.1416], zero_offset_ticks: 2048, direction: 1}
        joint2: {servo_id: 2, limits_rad: [-0.7, 2.2], zero_offset_ticks: 2048, direction: 1}
        joint3: {servo_id: 3, limits_rad: [-2.2, 2.2], zero_offset_ticks: 2048, direction: 1}
