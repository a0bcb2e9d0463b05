# Missions beyond the C: one case per kind of end-effector segment (circle, lemniscate,
# waypoints, line + hold) and one composed sequence, flown with Example 2's controller gains
# (config/scenarios/example2_oa.yaml) and no obstacle. The segment format is documented in
# aerial_manip_ros/core/trajectory.py. The paths stay at 0.9-1.2 m (the UAV 1.2-1.5 m) within
# about 1 m of the take-off point, at end-effector speeds up to about 0.25 m/s.
name: missions
title: "Missions: circle, figure-eight, waypoints, line + hold, a sequence"
description: >
  Take-off to the start of each mission, then the mission's segments (every segment at rest at
  its ends, so the end-effector reference is C² throughout), then a final hold; the paper's
  adaptive backstepping + NSB scheme with the Section IV gains of Example 2, no subtask active.
controller:
  nsb:
    lambda_task: [1.0, 1.0, 1.0]
    subtasks:
      obstacle_avoidance: {gain: 0.0, obstacles: []}
  uav:
    k1: [1.0, 1.0, 1.0]
    k2: [1.0, 1.0, 1.0]
    gamma_m: 1.0
    gamma_Fq: [0.001, 0.001, 0.0]
    m_hat0_kg: 3.1
  attitude:
    k3: 10.0
    k4: 10.0
    k5: 10.0
    k6: 10.0
    k7: 6.0
    k8: 2.0
    gamma_I: [1.0e+4, 1.0e+4, 1.0e+4]
    I_hat0_kgm2: [0.05, 0.05, 0.05]
    gamma_Theta: [0.1, 0.1, 0.1]
    Theta_hat0: [1.0, 1.0, 1.0]
    gamma_tauq: [0.1, 0.1]
  arm:
    k9: [1.0, 1.0, 1.0]
    k10: [1.0, 1.0, 1.0]
    gamma_N: 1.0
    gamma_I_eta: 1.0
mission:
  takeoff: {duration_s: 6.0, hold_s: 1.0}
  final_hold_s: 2.0
cases:
  - name: circle
    label: "circle"
    set:
      mission:
        segments:
          - {type: circle, center_m: [-0.3, 0.0, 1.0], radius_m: 0.4, start_angle_rad: 0.0,
             turns: 1.0, duration_s: 20.0, ramp_s: 3.0}
  - name: lemniscate
    label: "figure-eight"
    set:
      mission:
        segments:
          - {type: lemniscate, center_m: [-0.2, 0.0, 1.0], half_length_m: 0.5,
             heading_rad: 0.0, laps: 1, duration_s: 24.0, ramp_s: 3.0}
  - name: waypoints
    label: "waypoints"
    set:
      mission:
        segments:
          - type: waypoints
            points:
              - {t_s: 0.0, p_m: [0.2, 0.0, 1.0]}
              - {t_s: 5.0, p_m: [-0.2, 0.35, 1.1]}
              - {t_s: 10.0, p_m: [-0.6, 0.0, 0.9]}
              - {t_s: 15.0, p_m: [-0.2, -0.35, 1.0]}
              - {t_s: 20.0, p_m: [0.2, 0.0, 1.0]}
  - name: line_hold
    label: "line + hold"
    set:
      mission:
        segments:
          - {type: line, from_m: [0.2, 0.0, 1.0], to_m: [-0.5, 0.25, 1.2], duration_s: 8.0}
          - {type: hold, duration_s: 3.0}
          - {type: line, to_m: [0.1, -0.25, 0.9], duration_s: 8.0}
          - {type: hold, duration_s: 3.0}
  - name: sequence
    label: "arc, line, eight, hold, waypoints, circle"
    set:
      mission:
        segments:
          - {type: arc, center_m: [-0.3, 0.0, 1.0], radius_m: 0.4, start_angle_rad: 0.0,
             sweep_rad: 3.141592653589793, duration_s: 10.0}
          - {type: line, to_m: [-0.3, 0.0, 1.1], duration_s: 5.0}
          - {type: lemniscate, center_m: [-0.3, 0.0, 1.1], half_length_m: 0.35,
             heading_rad: 1.5707963267948966, laps: 1, duration_s: 16.0, ramp_s: 3.0}
          - {type: hold, duration_s: 2.0}
          - type: waypoints
            points:
              - {t_s: 3.0, p_m: [0.0, 0.2, 1.0]}
              - {t_s: 6.0, p_m: [0.1, 0.0, 0.95]}
          - {type: circle, center_m: [-0.2, 0.0, 0.95], radius_m: 0.3, start_angle_rad: 0.0,
             turns: -1.0, duration_s: 14.0, ramp_s: 3.0}
