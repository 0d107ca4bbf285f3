"""Braking under saturation on the paper case (docs/mpc.md, "Braking under saturation").

Usage::

    PYTHONPATH=. python benchmarks/braking_under_saturation.py [--sweep] [--set KEY=JSON ...]

Without ``--sweep``: the table of docs/mpc.md, one row per case (start offset from
``q(0) = (pi/3, -pi/3)`` rad and torque limit; the shipped case runs its 5 s, the others 2 s).
With ``--sweep``: the 84 starts of the reserve's sweep (offsets -0.2 .. 0.3 rad on joint 1 and
-0.3 .. 0.3 rad on joint 2, limits 18 and 20 N m, starts beyond the wall left out), 1.6 s each,
and the counts of its table. ``--set controller.params.proposed.torque_margin_beyond_first_Nm=0``
(JSON values) runs either on a changed scenario. About 4 s without ``--sweep``, 11 s with it.

Columns: pass beyond P1 = the largest distance of the tip past P1 = (1.5, 0.4) m along the
approach direction (the start to P1), mm; penetration = the largest ``x - 1.5 m`` (the wall is
at P1), mm; joint 1 at its bound = the time joint 1's command spent within 0.05 N m of
``T_max - torque_margin_Nm`` during the approach, s; the rest are ``compute_metrics``'.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from vampc.analysis.metrics import compute_metrics
from vampc.controllers.mpc.problem import MPCProgrammeParams
from vampc.scenario.load import scenario_from_config
from vampc.scenario.schema import parse_scenario_dict
from vampc.sim.loop import simulate
from vampc.sweep.spec import set_key

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "two_link_paper.yaml"
Q0_RAD = (math.pi / 3, -math.pi / 3)
P1_M = np.array([1.5, 0.4])
WALL_X_M = 1.5
PROPOSED = "controller.params.proposed"
#: (name, offset of joint 1, offset of joint 2 [rad], torque limit [N m], duration [s]).
CASES = (
    ("shipped (20 N m)", 0.0, 0.0, 20.0, 5.0),
    ("shipped start, 18 N m", 0.0, 0.0, 18.0, 2.0),
    ("shipped start, 16 N m", 0.0, 0.0, 16.0, 2.0),
    ("(+0.1, 0), 20 N m", 0.1, 0.0, 20.0, 2.0),
    ("(+0.2, 0), 20 N m", 0.2, 0.0, 20.0, 2.0),
    ("(+0.2, -0.2), 20 N m", 0.2, -0.2, 20.0, 2.0),
    ("(+0.3, 0), 20 N m", 0.3, 0.0, 20.0, 2.0),
    ("(0, +0.3), 20 N m", 0.0, 0.3, 20.0, 2.0),
    ("(+0.2, +0.3), 20 N m", 0.2, 0.3, 20.0, 2.0),
    ("(-0.1, +0.2), 18 N m", -0.1, 0.2, 18.0, 2.0),
    ("(0, +0.2), 18 N m", 0.0, 0.2, 18.0, 2.0),
    ("(+0.1, 0), 18 N m", 0.1, 0.0, 18.0, 2.0),
    ("(+0.2, -0.2), 18 N m", 0.2, -0.2, 18.0, 2.0),
)


def run_case(
    offset_rad: tuple[float, float], limit_Nm: float, duration_s: float, sets: dict[str, Any]
) -> dict[str, Any]:
    """One run of the paper case from ``q(0) + offset`` with ``limit_Nm``: the table's columns."""
    data = yaml.safe_load(SCENARIO.read_text(encoding="utf-8"))
    data["robot"]["urdf"] = str((SCENARIO.parent / data["robot"]["urdf"]).resolve())
    set_key(data, "initial_state.q_rad", [Q0_RAD[0] + offset_rad[0], Q0_RAD[1] + offset_rad[1]])
    set_key(data, "robot.torque_limit_Nm", limit_Nm)
    for key, value in sets.items():
        set_key(data, key, value)
    scenario = scenario_from_config(parse_scenario_dict(data, file=SCENARIO), SCENARIO)
    log = simulate(scenario, duration_s=duration_s)
    m = compute_metrics(log, scenario)
    approach = log.phase == scenario.config.metrics.approach_phase
    tip = log.position_world[:, :2]
    direction = (P1_M - tip[0]) / np.linalg.norm(P1_M - tip[0])
    margin = sets.get(f"{PROPOSED}.torque_margin_Nm", MPCProgrammeParams().torque_margin_Nm)
    at_bound = np.abs(log.tau_cmd_Nm[approach, 0]) >= limit_Nm - margin - 0.05
    solve = m["mpc_solve_ms"] or {}
    return {
        "pass_mm": 1e3 * float(np.max((tip[approach] - P1_M) @ direction)),
        "penetration_mm": 1e3 * float(np.max(tip[approach, 0] - WALL_X_M)),
        "joint1_at_bound_s": float(np.count_nonzero(at_bound))
        / scenario.config.simulation.plant_rate_Hz,
        "convergence_time_s": m["convergence_time_s"],
        "max_commanded_torque_Nm": m["max_commanded_torque_Nm"],
        "torque_limit_violation_Nm": m["torque_limit_violation_Nm"],
        "mpc_median_ms": solve.get("median"),
        "mpc_p95_ms": solve.get("p95"),
    }


def _fmt(value: float | None, digits: int) -> str:
    return "none" if value is None else f"{value:.{digits}f}"


def cases_table(sets: dict[str, Any]) -> str:
    """The per-case table (markdown)."""
    lines = [
        "| case | joint 1 at its bound [s] | pass beyond P1 [mm] | penetration [mm] | "
        "convergence [s] | max abs commanded torque [N m] | torque limit violation [N m] | "
        "MPC median / p95 [ms] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, d1, d2, limit, duration in CASES:
        r = run_case((d1, d2), limit, duration, sets)
        lines.append(
            f"| {name} | {r['joint1_at_bound_s']:.2f} | {r['pass_mm']:.1f} | "
            f"{r['penetration_mm']:.2f} | {_fmt(r['convergence_time_s'], 3)} | "
            f"{r['max_commanded_torque_Nm']:.2f} | {r['torque_limit_violation_Nm']:.2f} | "
            f"{_fmt(r['mpc_median_ms'], 2)} / {_fmt(r['mpc_p95_ms'], 2)} |"
        )
    return "\n".join(lines)


def sweep_counts(sets: dict[str, Any]) -> dict[str, Any]:
    """The 84 starts: how many pass P1 by > 5 mm, converge after 1.0 s (or not), violate."""
    rows = []
    for limit in (20.0, 18.0):
        for d1 in (-0.2, -0.1, 0.0, 0.1, 0.2, 0.3):
            for d2 in (-0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3):
                q1, q12 = Q0_RAD[0] + d1, Q0_RAD[0] + d1 + Q0_RAD[1] + d2
                if math.cos(q1) + 0.8 * math.cos(q12) > WALL_X_M - 0.01:  # tip at the wall
                    continue
                rows.append(run_case((d1, d2), limit, 1.6, sets))
    slow = [r for r in rows if (r["convergence_time_s"] or math.inf) > 1.0]
    return {
        "starts": len(rows),
        "pass_over_5_mm": sum(r["pass_mm"] > 5.0 for r in rows),
        "not_converged_within_1_s": len(slow),
        "torque_limit_violated": sum(r["torque_limit_violation_Nm"] > 0.0 for r in rows),
        "largest_pass_mm": round(max(r["pass_mm"] for r in rows), 2),
        "latest_convergence_s": max((r["convergence_time_s"] or math.inf) for r in rows),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--sweep", action="store_true", help="the 84 starts instead of the cases")
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=JSON", help="scenario override"
    )
    args = parser.parse_args()
    sets = {}
    for item in args.set:
        key, _, value = item.partition("=")
        sets[key] = json.loads(value)
    print(json.dumps(sweep_counts(sets)) if args.sweep else cases_table(sets))


if __name__ == "__main__":
    main()
