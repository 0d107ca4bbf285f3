# The example of docs/sweeps.md: a 1 x 2 grid crossed with 3 stiffness samples, 2 seeds and 2
# controllers = 24 runs. `vampc sweep sweeps/example.yaml --out runs/sweep-example`
description: "Force noise x wall stiffness on the paper case, proposed vs classical MPC (2 s runs)"
scenario: ../scenarios/two_link_paper.yaml
controllers: [proposed, classical]
seeds: [0, 1]
vary:
  simulation.duration_s: [2.0]
  force_sensor.noise_std_N: [0.0, 0.1]
  environment.planes[0].stiffness_N_per_m: {uniform: [3000, 30000], samples: 3}
rules:
  torque_limit_violation_Nm: "<= 0"
