"""The paper's case in closed loop from Python: Section 5, the proposed MPC (Controller 1).

The shipped scenario ``two_link_paper`` is the planar two-link arm of Eq. 29 seen by a fixed
camera; the tool approaches P1 = (1.5, 0.4) m on the wall x = 1.5 m, then presses with
F_d = 10 N from 2 s to 4 s while sliding along the wall (Eq. 31). The simulator runs the plant
and the joint/force sensors at 1 kHz and the camera and the MPC at 50 Hz (Section 5.2).

Run: ``python examples/closed_loop.py [--duration S] [--figure FILE.png]``.
"""

from __future__ import annotations

import argparse

import numpy as np

import vampc


def main() -> None:
    """Simulate ``proposed`` on ``two_link_paper``, print the key metrics, optionally plot."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=None, help="simulated time, s")
    parser.add_argument("--figure", default=None, help="save the contact force plot to FILE")
    args = parser.parse_args()

    scenario = vampc.load_scenario("two_link_paper")  # a shipped name, or a path to a YAML file
    q0 = scenario.initial_q
    print(f"q(0) = {np.round(q0, 4)} rad -> s(0) = {np.round(scenario.features(q0), 1)} px")
    print(f"s_d(0) = {np.round(scenario.desired_features(0.0), 1)} px (P1 seen by the camera)")

    log = vampc.simulate(scenario, "proposed", duration_s=args.duration)
    metrics = vampc.compute_metrics(log, scenario)

    # F_n: the contact force the tool exerts, along the command's direction d (Eq. 10).
    normal_force_N = log.force_world_N @ log.force_direction_world
    print(f"simulated {log.t_s[-1]:.2f} s in {log.wall_time_s:.2f} s of wall time")
    tolerance_px = metrics["convergence_tolerance_px"]
    converged_s = metrics["convergence_time_s"]  # None if the image error never settles
    converged = "not reached" if converged_s is None else f"{converged_s:.3f} s"
    print(f"convergence time (image error < {tolerance_px} px): {converged}")
    print(f"force overshoot above F_d: {metrics['force_overshoot_N']:.3f} N")
    print(f"peak F_n: {normal_force_N.max():.3f} N (F_d = {log.force_command_N.max():.1f} N)")
    limit = float(log.torque_limit_Nm.max())
    print(f"max |commanded torque|: {metrics['max_commanded_torque_Nm']:.2f} N m (limit {limit})")

    if args.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7.0, 3.5))
        ax.plot(log.t_s, log.force_command_N, "--", label="F_d (command)")
        ax.plot(log.t_s, normal_force_N, label="F_n (proposed)")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("normal force [N]")
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.figure, dpi=120)
        print(f"figure written to {args.figure}")


if __name__ == "__main__":
    main()
