# 200-run Monte Carlo of the paper case (Section 5): 100 joint draws of force-sensor noise, wall
# stiffness and start pose, for the proposed and the classical MPC, 4 s each (the 10 N command
# runs from 2 s to 4 s). `vampc sweep sweeps/monte_carlo.yaml` (docs/sweeps.md).
#
# The wall stiffness is the true wall's, which the controllers' contact model shares: a
# mismatch between the two needs the model-mismatch keys of issue 8.
description: "Paper case: force noise, wall stiffness and start pose drawn 100 times, proposed vs classical"
scenario: ../scenarios/two_link_paper.yaml
controllers: [proposed, classical]
seeds: [0]
sample_seed: 0
vary:
  simulation.duration_s: [4.0]
  force_sensor.noise_std_N: {uniform: [0.0, 0.1], samples: 100}
  environment.planes[0].stiffness_N_per_m: {log_uniform: [3000.0, 30000.0], samples: 100}
  initial_state.q_rad[0]: {normal: [1.0471975511965976, 0.02], samples: 100}
  initial_state.q_rad[1]: {normal: [-1.0471975511965976, 0.02], samples: 100}
rules:
  torque_limit_violation_Nm: "<= 0"
  image_bound_violation_px: "<= 0"
  convergence_time_s: "<= 1.5"
  force_overshoot_N: "<= 0.5"          # delta_f of Eq. 28 (force_tolerance_N)
