# The polishing pass of panda_eye_in_hand.yaml with all 7 arm joints: the camera pose pins 6
# of them, and the MPC's posture term (q_posture, docs/mpc.md "Posture") holds the self-motion
# the four points leave free. Without it (q_posture: 0) the plan drifts 1.85 rad along the
# self-motion and the pass misses its force targets (1.22 N overshoot; docs/reproduction.md).
name: panda_7dof_eye_in_hand
description: "Panda, all 7 joints, wrist camera on four table points, 10 N polishing pass, MuJoCo, mu = 0.3, posture term"

robot:
  example_robot_data: panda
  # All 7 arm joints (the fingers locked, closed).
  active_joints: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5,
                  panda_joint6, panda_joint7]
  ee_frame: panda_hand_tcp                 # between the fingertips: the point that touches
  gravity_m_s2: [0.0, 0.0, -9.81]
  acceleration_limit_rad_s2: 5.0           # torque and velocity limits from the URDF

initial_state:                             # tool at (0.47, -0.05, 0.25) m, pointing down
  q_rad: [-0.1060, -0.1191, 0.0, -2.4244, 0.0, 2.3054, 0.6794]

camera:
  resolution_px: [640, 480]
  fx_px: 600.0
  frame_rate_Hz: 50.0
  eye_in_hand:                             # tool frame: x = world x, y = -world y, z down
    frame: panda_hand_tcp                  # the mount frame must be the end effector (the path)
    position_m: [0.06, 0.0, -0.15]         # optical axis = the tool's z axis (straight down)

features:                                  # a 4 cm square on the table, 6 cm ahead of the pass
  frame: world
  points_m: [[0.58, 0.02, 0.10], [0.54, 0.02, 0.10], [0.54, -0.02, 0.10], [0.58, -0.02, 0.10]]

environment:
  planes:
    - point_world_m: [0.0, 0.0, 0.10]
      normal_world: [0.0, 0.0, 1.0]        # free space above the table
      stiffness_N_per_m: 10000.0
      damping_Ns_per_m: 0.57
      friction: 0.3                        # Coulomb, MuJoCo only

trajectory:
  rpy_rad: [3.141592653589793, 0.0, 0.0]   # the tool pointing straight down
  phases:
    - {name: approach, kind: hold, start_s: 0.0, end_s: 1.5, from_m: [0.50, -0.02, 0.10]}
    - {name: interaction, kind: linear, start_s: 1.5, end_s: 5.0,
       from_m: [0.50, -0.02, 0.10], to_m: [0.50, 0.02, 0.10]}

force_command:
  direction_world: [0.0, 0.0, -1.0]
  segments:
    - {start_s: 2.0, end_s: 4.0, force_N: 10.0}

controller:
  name: proposed
  params:
    proposed:
      force_tolerance_N: 0.5               # delta_f of Eq. 28
      # q_u: the default 0.001 (the paper's). A heavier acceleration weight is the Hessian floor
      # of long horizons: at N = 20 q_u = 1 makes the MPC step 10x shorter for 0.09 N more
      # overshoot; at this N = 6, 0.1 and 1 give 0.524 N and 0.204 N of overshoot against
      # 0.113 N (docs/performance.md, "Issue 10, fifth session"; 0.114 N with the row screening).
      # The table is known to about 1 mm: a 2 mm landing band (the default 5 mm costs the
      # eye-in-hand approach 1.5 s of creeping along the optical axis, 1 mm ~ 1 px here). On
      # this MuJoCo table (mu = 0.3) the defaults press 0.77 N past F_d + delta_f at the first
      # rise; a 5 mm/s approach and a 0.3 N force margin keep it 0.39 N above F_d (measured).
      force_reference: {landing_band_m: 0.002, approach_speed_m_s: 0.005}
      force_margin_N: 0.3
      # The posture term: the joints the features do not see are pulled to the start posture
      # (posture_q_rad: null). 1000 /rad^2: measured from this start, from (0.52, -0.06, 0.28) m,
      # at 15 N and with 0.1 N of force noise (docs/reproduction.md); 30 holds the self-motion
      # too weakly: its settled error follows the QP's rounding (-0.61 N, -0.027 N screened).
      q_posture: 1000.0
      sqp: {mode: rti}

simulation:
  duration_s: 5.0
  plant_rate_Hz: 1000.0
  seed: 0
  engine: mujoco

metrics:
  convergence_tolerance_px: 5.0
