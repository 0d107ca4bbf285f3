"""The proposed MPC alone: one state of the paper's case, one solve, and what it returns.

At time t the MPC of docs/mpc.md (Eq. 20-28) takes the measured state (q0, dq0), the camera
frame s0 and the measured force F0, and plans the joint accelerations u_0 .. u_{N_c-1} that
track the reference features over the horizon,

    s_r,i = s_d(t + i dt) + e_s(t),   i = 1 .. N_p          (Eq. 18, e_s: visual admittance)

subject to the torque (Eq. 24-25), image (Eq. 27), terminal (Eq. 26) and force (Eq. 28) rows,

    F_i <= F*(t + i dt) + delta_f.

The state is the one the closed loop reaches at ``--time`` (default 2.5 s: pressing 10 N on the
wall); ``--time 0`` takes the initial state of the scenario.

Run: ``python examples/mpc_one_state.py [--time T]``.
"""

from __future__ import annotations

import argparse

import numpy as np

import vampc


def main() -> None:
    """Build the proposed controller's MPC, solve it once at one state, print the result."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--time", type=float, default=2.5, help="time of the state, s")
    args = parser.parse_args()

    scenario = vampc.load_scenario("two_link_paper")
    controller = vampc.build_controller(scenario, "proposed")
    solver, programme = controller.solver, controller.programme

    t = args.time
    if t > 0.0:  # the closed loop up to t; the state, frame, force and s_r it has there
        log = vampc.simulate(scenario, "proposed", duration_s=t)
        q0, dq0 = log.q[-1], log.dq[-1]
        s0 = log.features_px[-1]  # a camera frame arrives at every multiple of 20 ms
        f0 = log.force_measured_N[-1]
        e_s = log.reference_features_px[-1] - log.desired_features_px[-1]  # Eq. 18
    else:
        q0, dq0 = scenario.initial_q, scenario.initial_dq
        s0, f0, e_s = scenario.features(q0), np.zeros(3), 0.0

    dt, n_p = programme.prediction_dt_s, programme.horizon_steps
    times_s = t + dt * np.arange(1, n_p + 1)
    force_command = scenario.force_command
    stage = vampc.MPCStage(
        t_s=t,
        q0=q0,
        dq0=dq0,
        features_px=s0,
        force_world_N=f0,
        force_direction_world=force_command.direction_world,
        reference_features_px=np.array([scenario.desired_features(ti) for ti in times_s]) + e_s,
        force_upper_N=np.array([force_command.magnitude_N(ti) for ti in times_s])
        + programme.force_tolerance_N,  # F* + delta_f, Eq. 28
    )
    solution = solver.solve(stage)

    np.set_printoptions(precision=4, suppress=True)
    d = force_command.direction_world
    print(f"state at t = {t} s: q0 = {q0} rad, dq0 = {dq0} rad/s, F0 = {f0 @ d:.3f} N")
    print(f"horizon: N_p = {n_p}, N_c = {programme.control_horizon_steps}, dt = {dt} s")
    print(f"QP: {solver.n_u} variables (u_0 .. u_{{N_c-1}}), {solver.n_rows} rows")
    for constraint in solver.constraints:
        box = " + a box on the variables" if constraint.box() is not None else ""
        print(f"  {constraint.family:<15} {constraint.n_rows:>3} rows{box}")
    print(
        f"solver {solver.name} ({solver.mode}): status {solution.status}, "
        f"{solution.sqp_iterations} SQP iteration(s), {solution.qp_iterations} QP iterations, "
        f"{solution.solve_time_ms:.2f} ms"
    )
    print("plan u_i [rad/s^2], i = 0 .. N_c-1:", solution.u, sep="\n")
    print(
        "predicted s_i - s_r,i [px], i = 1 .. N_p:",
        solution.s_pred[1:] - stage.reference_features_px,
        sep="\n",
    )
    print(
        f"predicted F_i [N], i = 1 .. N_p: {solution.force_pred[1:]} (bound {stage.force_upper_N})"
    )
    print("predicted torques [N m], i = 0 .. N_p-1:", solution.torque_pred, sep="\n")
    evaluation = solver.evaluate(stage, solution.u)
    print(f"exact cost J = {evaluation.cost:.4g}; largest row violation per family:")
    for family, value in evaluation.violations.items():
        print(f"  {family:<15} {value:.3g}")


if __name__ == "__main__":
    main()
