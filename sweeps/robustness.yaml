# The robustness table (issue 8, item 6): one case per row, for proposed, classical and PVFC.
# `vampc sweep sweeps/robustness.yaml` rewrites docs/robustness.md (its rules and cases tables); the
# full report is runs/sweep-robustness/summary.md (docs/sweeps.md).
#
# The model-mismatch rows change the controller's own models (`controller_model:`,
# docs/scenarios.md "Model mismatch"); the plant, the sensors and the metrics keep the truth.
#
# Rules: issue 8's targets for `proposed`. The force bound allows 3 sigma of the force noise
# (0.5 + 3 sigma N) and the settled force 0.4 N at 0.3 N of noise: the noisy cases set their
# own thresholds (`rules:` in a case replaces the sweep's rule on that metric).
description: "Robustness of the paper case to sensor noise and bias, model mismatch (wall, robot, camera), torque limit and start pose"
scenario: ../scenarios/two_link_paper.yaml
controllers: [proposed, classical, pvfc]
seeds: [0]
cases:
  - {name: nominal}
  - {name: force noise 0.02 N, set: {force_sensor.noise_std_N: 0.02}, seeds: [0, 1, 2],
     rules: {peak_force_above_command_N: "<= 0.56"}}
  - {name: force noise 0.1 N, set: {force_sensor.noise_std_N: 0.1}, seeds: [0, 1, 2],
     rules: {peak_force_above_command_N: "<= 0.8"}}
  - {name: force noise 0.3 N, set: {force_sensor.noise_std_N: 0.3}, seeds: [0, 1, 2],
     rules: {peak_force_above_command_N: "<= 1.4", settled_force_error_N: "abs <= 0.4"}}
  - {name: force bias +0.2 N, set: {force_sensor.bias_N: [0.2, 0.0, 0.0]}}
  - {name: force bias -0.2 N, set: {force_sensor.bias_N: [-0.2, 0.0, 0.0]}}
  - {name: pixel noise 1 px, set: {camera.pixel_noise_std_px: 1.0}, seeds: [0, 1, 2]}
  - {name: wall stiffness model x0.3, set: {controller_model.environment.stiffness_scale: 0.3}}
  - {name: wall stiffness model x3, set: {controller_model.environment.stiffness_scale: 3.0}}
  - {name: wall model 5 mm nearer, set: {controller_model.environment.plane_offset_m: 0.005}}
  - {name: wall model 5 mm farther, set: {controller_model.environment.plane_offset_m: -0.005}}
  - {name: link masses model -10 %, set: {controller_model.robot.link_mass_scale: 0.9}}
  - {name: link masses model +10 %, set: {controller_model.robot.link_mass_scale: 1.1}}
  - {name: focal length model -5 %, set: {controller_model.camera.focal_length_scale: 0.95}}
  - {name: focal length model +5 %, set: {controller_model.camera.focal_length_scale: 1.05}}
  - {name: principal point model +10 px, set: {controller_model.camera.principal_point_offset_px: [10.0, 10.0]}}
  - {name: camera position model 1 cm, set: {controller_model.camera.position_offset_m: [0.0, 0.0, 0.01]}}
  - {name: camera rotation model 1 degree, set: {controller_model.camera.rpy_offset_rad: [0.0175, 0.0, 0.0]}}
  - {name: torque limit 18 N m, set: {robot.torque_limit_Nm: 18.0}}
  - {name: "start q0 + (0.1, 0) rad", set: {initial_state.q_rad: [1.1471975511965976, -1.0471975511965976]}}
  - {name: "start q0 + (-0.1, 0.1) rad", set: {initial_state.q_rad: [0.9471975511965976, -0.9471975511965976]}}
  - {name: "start q0 + (0, -0.2) rad", set: {initial_state.q_rad: [1.0471975511965976, -1.2471975511965976]}}
publish: ../docs/robustness.md              # the table page, rewritten by each run of this sweep
rules:                                    # issue 8, item 6: what every `proposed` row must show
  torque_limit_violation_Nm: "<= 0"
  image_bound_violation_px: "<= 0"
  convergence_time_s: "<= 1.2"
  peak_force_above_command_N: "<= 0.5"    # F <= F_d + delta_f at all times (delta_f of Eq. 28)
  settled_force_error_N: "abs <= 0.2"     # mean F - F_d over a segment's last second
  release_time_s: "<= 0.3"                # under 0.1 N within 0.3 s once F_d returns to 0
columns:                                  # the robustness table's columns (issue 8, item 6)
  - convergence_time_s
  - peak_force_above_command_N
  - settled_force_error_N
  - release_time_s
  - max_commanded_torque_Nm
  - torque_limit_violation_Nm
  - image_bound_violation_px
