# The paper's flight experiment (Section V): the rig's hexarotor and arm under OptiTrack, PX4
# closing the attitude loop ("the attitude of the hexarotor is controlled by the built-in
# Pixhawk controller"), OA with k_sub = 0 vs 0.1 around a ground obstacle at
# p_ob = [0.974, 0.02, 0.165], with the Section V gains as printed.
# Ours, where the paper gives nothing: the path (a horizontal C, like Example 2's, whose +x end
# passes the end-effector 0.2 m beyond the obstacle and the UAV 0.65 m above it, about 28 s into
# the flight: the paper's UAV climbs from t = 25 s), the obstacle's R = 0.8 m and r = 0.5 m, and
# the arm gains (config/rig.yaml's, tuned on the twin: Section V prints none).
# The paper prints k₃ = diag{2.2, 2.8, 4.1}; our attitude loop has one k₃ per axis as k3, k5, k7
# (roll, pitch, yaw): that is where they go. They act only with inner_loop: paper; the rig's
# Pixhawk (inner_loop: px4, PX4's default gains) is what flies here, as in the experiment.
name: section5_experiment
title: "Section V: flight experiment (OA, ground obstacle)"
description: >
  Take-off, then a C-shaped end-effector path at 0.5 m whose far end passes over a ground
  obstacle at [0.974, 0.02, 0.165] (R = 0.8 m, r = 0.5 m). PX4 flies the attitude loop, the
  paper's adaptive position and arm loops run at 200 and 100 Hz on MOCAP at 120 Hz with the
  rig's OptiTrack noise (1 mm, 0.5°), 4 ms latency and the rig's MOCAP filter. k_sub = 0 vs
  0.1, Section V gains.
controller:
  inner_loop: px4                # the Pixhawk's attitude P + rate PID (PX4 defaults)
  nsb:
    lambda_task: [0.05, 0.05, 0.1]   # λ = diag{0.05, 0.05, 0.1}
    null_space_rate_rad_s: 0.5       # config/rig.yaml's reference node
    subtasks:
      obstacle_avoidance:
        gain: 0.1
        obstacles:
          - {center_m: [0.974, 0.02, 0.165], activation_distance_m: 0.8, safety_distance_m: 0.5}
  uav:                           # k₁ = k₂ = diag{1, 1, 1}, γ_m = 0.1, γ_Fq = diag{0.01, 0.01, 0}
    k1: [1.0, 1.0, 1.0]
    k2: [1.0, 1.0, 1.0]
    gamma_m: 0.1
    gamma_Fq: [0.01, 0.01, 0.0]
    m_hat0_kg: 3.1               # m̂(0) = 3.1
  attitude:                      # k₃ = diag{2.2, 2.8, 4.1}; Î(0) = 0.05, Θ̂(0) = 1, τ̂(0) = 0
    k3: 2.2
    k5: 2.8
    k7: 4.1
    I_hat0_kgm2: [0.05, 0.05, 0.05]
    Theta_hat0: [1.0, 1.0, 1.0]
  arm:                           # config/rig.yaml's arm controller
    k9: [4.0, 3.0, 3.0]
    k10: [4.0, 3.0, 3.0]
    gamma_N: 20.0
    gamma_I_eta: 1.0
mission:
  takeoff: {duration_s: 6.0, hold_s: 1.0}
  c_path:
    center_m: [0.666, 0.02, 0.5]
    radius_m: 0.5
    start_angle_rad: -3.141592653589793   # −π: the C opens toward −y after its +x end
    sweep_rad: 4.71238898038469           # 3π/2, counter-clockwise: −π → π/2
    duration_s: 35.0
  final_hold_s: 3.0
measurement:                     # OptiTrack as config/rig.yaml's mocap filter assumes it
  noise_position_m: 0.001
  noise_attitude_rad: 0.0087
  latency_s: 0.004               # config/twin.yaml's MOCAP latency
  seed: 5
  filter:                        # the rig's MOCAP filter, config/rig.yaml's settings
    transform: {frame: enu}      # (the twin reports in W)
    position_std_m: 0.001
    attitude_std_rad: 0.0087
    accel_noise_m_s2_rtHz: 1.0
    angular_accel_noise_rad_s2_rtHz: 20.0
    gate_m: 0.2
    stale_after_s: 0.1
    frozen_after_s: 0.1
cases:
  - name: without_oa
    label: "k_sub = 0"
    set: {controller: {nsb: {subtasks: {obstacle_avoidance: {gain: 0.0}}}}}
  - name: with_oa
    label: "k_sub = 0.1"
    set: {controller: {nsb: {subtasks: {obstacle_avoidance: {gain: 0.1}}}}}
