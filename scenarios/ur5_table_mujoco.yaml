# The UR5 table case (ur5_table.yaml) on the MuJoCo plant: the same robot, camera, table and
# references; the plant is the URDF in MuJoCo with its contact solver (simulation.engine).
name: ur5_table_mujoco
description: "The UR5 table case (ur5_table) on the MuJoCo plant: its contact solver, frictionless table"

robot:
  example_robot_data: ur5
  ee_frame: tool0
  gravity_m_s2: [0.0, 0.0, -9.81]
  acceleration_limit_rad_s2: 5.0          # torque and velocity limits from the URDF

initial_state:                             # tool at (0.487, 0.109, 0.432) m, pointing down
  q_rad: [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]

camera:
  resolution_px: [640, 480]
  fx_px: 600.0
  frame_rate_Hz: 50.0
  eye_to_hand:                             # 1 m from the work area, looking 37 deg downwards
    position_world_m: [0.45, -0.6, 0.9]
    rpy_rad: [-2.214297435588181, 0.0, 0.0]

features:
  frame: tool0
  points_m: [[0.05, 0.05, 0.0], [-0.05, 0.05, 0.0], [-0.05, -0.05, 0.0], [0.05, -0.05, 0.0]]

environment:
  planes:
    - point_world_m: [0.0, 0.0, 0.30]
      normal_world: [0.0, 0.0, 1.0]        # free space above the table
      stiffness_N_per_m: 10000.0
      damping_Ns_per_m: 0.57

trajectory:                                # orientation: the initial one
  phases:
    - {name: approach, kind: hold, start_s: 0.0, end_s: 1.5, from_m: [0.45, 0.15, 0.30]}
    - {name: interaction, kind: linear, start_s: 1.5, end_s: 5.0,
       from_m: [0.45, 0.15, 0.30], to_m: [0.45, 0.185, 0.30]}

force_command:
  direction_world: [0.0, 0.0, -1.0]
  segments:
    - {start_s: 2.0, end_s: 4.0, force_N: 10.0}

controller:
  name: proposed                           # Controller 1; `vampc run -c classical|pvfc|ibvs`
  params:                                  # per controller; every parameter has a default
    proposed:                              # Controller 1; docs/mpc.md lists every key
      force_tolerance_N: 0.5               # delta_f of Eq. 28 (the paper gives no value)
      admittance: {stiffness_N_per_m: 0.0} # Eq. 16-19, pure-damper K_S; `null`: no admittance
      sqp: {mode: rti}                     # ProxSuite SQP: one QP per MPC call (or `sqp`)

simulation:
  duration_s: 5.0
  plant_rate_Hz: 1000.0
  seed: 0
  engine: mujoco                           # the MuJoCo plant (docs/theory.md)

metrics:
  convergence_tolerance_px: 5.0
