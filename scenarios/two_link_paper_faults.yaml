# The "Done when" fault case of issue 9 (docs/reliability.md, "Faults"): the paper scenario of
# two_link_paper.yaml with half of the camera frames dropped at random, 1 px pixel noise and the
# feature occluded for 0.2 s in the middle of the 10 N push (interaction phase, F_d from 2 s to
# 4 s). The occlusion ends the run in the controlled stop: brake within the torque limits, then
# hold with gravity compensation and no pushing. tests/test_faults.py checks it.
name: two_link_paper_faults
description: "Paper scenario with faults: 50 % camera frames dropped, 1 px noise, a 0.2 s occlusion at 10 N"

robot:
  urdf: ../robots/two_link/two_link.urdf   # swap the robot here (or use example_robot_data: ur5)
  ee_frame: tool
  gravity_m_s2: [0.0, -9.81, 0.0]          # Eq. 29: the arm moves in the x-y plane, gravity along -y
  torque_limit_Nm: 20.0                    # Eq. 30
  acceleration_limit_rad_s2: 5.0           # Eq. 30

initial_state:                             # Table 1: q(0) = (pi/3, -pi/3), tip at (1.300, 0.866) m
  q_rad: [1.0471975511965976, -1.0471975511965976]
  dq_rad_s: [0.0, 0.0]

camera:                                    # Section 5.1: f = 10 mm, 100 px/mm -> 1000 px
  resolution_px: [1280, 720]
  focal_length_mm: 10.0
  pixels_per_mm: 100.0
  principal_point_px: [0.0, 0.0]           # docs/paper_notes.md: only this keeps P1 in the image
  frame_rate_Hz: 50.0
  pixel_noise_std_px: 1.0                  # 1 px Gaussian noise per pixel value (seeded)
  eye_to_hand:
    position_world_m: [0.0, 0.0, -2.0]     # looks along +z at the x-y plane, depth 2 m
    rpy_rad: [0.0, 0.0, 0.0]
  image_lower_px: [0.0, 0.0]               # Eq. 30
  image_upper_px: [1280.0, 720.0]

features:
  frame: tool
  points_m: [[0.0, 0.0, 0.0]]              # one point at the tool tip

environment:                               # frictionless unilateral wall at x = 1.5 m (Eq. 10, K_M = 0)
  planes:
    - point_world_m: [1.5, 0.0, 0.0]
      normal_world: [-1.0, 0.0, 0.0]       # free space is x < 1.5 m
      stiffness_N_per_m: 10000.0
      damping_Ns_per_m: 0.57

force_sensor:
  rate_Hz: 1000.0
  noise_std_N: 0.0

trajectory:                                # Eq. 31 as printed: y = 0.4 + 0.01 (t - 1.5) m, ends at 0.435 m
  phases:
    - {name: approach, kind: hold, start_s: 0.0, end_s: 1.5, from_m: [1.5, 0.4, 0.0]}
    - {name: interaction, kind: linear, start_s: 1.5, end_s: 5.0,
       from_m: [1.5, 0.4, 0.0], to_m: [1.5, 0.435, 0.0]}

force_command:                             # 10 N along x from 2 s to 4 s
  direction_world: [1.0, 0.0, 0.0]
  segments:
    - {start_s: 2.0, end_s: 4.0, force_N: 10.0}

controller:
  name: proposed                           # Controller 1; `vampc run -c classical|pvfc|ibvs`
  params:                                  # per controller; every parameter has a default
    proposed:                              # Controller 1; docs/mpc.md lists every key
      horizon_steps: 6                     # N_p; the programme's keys sit at this level
      control_horizon_steps: 5             # N_c
      prediction_dt_s: 0.1                 # dt of Eq. 23
      force_tolerance_N: 0.5               # delta_f of Eq. 28 (the paper gives no value)
      rate_Hz: 50.0                        # MPC rate, with the camera
      force_estimation: {}                 # filter, tare, contact, wall estimate (docs/force_estimation.md)
      force_reference: {}                  # beyond the paper: F_d / k_est + correction, release,
                                           # soft landing (docs/theory.md); `null`: the paper's
                                           # generator below, with these gains
      admittance:                          # Eq. 16-19; `admittance: null`: no force feedback
        kp: 5.0e-4                         # K_p of Eq. 19
        ki_per_s: 6.0e-4                   # K_i
        kd_s: 2.0e-5                       # K_d
        stiffness_N_per_m: 0.0             # K_S: the pure-damper reading (docs/theory.md)
        damping_Ns_per_m: 0.57             # K_D
      sqp: {mode: rti}                     # ProxSuite SQP: one QP per MPC call (or `sqp`)

simulation:
  duration_s: 5.0
  plant_rate_Hz: 1000.0
  seed: 0

metrics:
  convergence_tolerance_px: 5.0
  approach_phase: approach

faults:                                    # docs/reliability.md, "Faults"
  camera:
    drop_probability: 0.5                  # half of the frames never arrive (seed + 2)
  feature_occlusions:
    - {point: 0, start_s: 3.0, end_s: 3.2} # the tool-tip point hidden for 0.2 s at F_d = 10 N

safety:
  force_limit_N: 15.0                      # 1.5 F_d: stop well before a harmful push
