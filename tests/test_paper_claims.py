"""Section 5.2's claims, checked in closed loop on the shipped scenarios (docs/reproduction.md).

The full 5 s paper case is short enough to run for every controller (about 0.5-1.5 s each);
the UR5 runs are cut to the approach phase.
"""

from __future__ import annotations

import pytest

from vampc.analysis.metrics import compute_metrics
from vampc.scenario.load import Scenario
from vampc.sim.loop import Log, simulate

DELTA_F_N = 0.5  # force_tolerance_N of the paper scenario


@pytest.fixture(scope="module")
def paper_runs(paper_scenario: Scenario) -> dict[str, tuple[Log, dict]]:
    runs = {}
    for name in ("proposed", "classical", "pvfc"):
        log = simulate(paper_scenario, name)
        runs[name] = (log, compute_metrics(log, paper_scenario))
    return runs


def test_proposed_keeps_force_torque_and_image_constraints(paper_runs) -> None:
    log, m = paper_runs["proposed"]
    assert m["force_overshoot_N"] <= DELTA_F_N + 5e-3  # Eq. 28, soft: residue below 5 mN
    assert m["max_commanded_torque_Nm"] <= 20.0  # Eq. 24-25 with the 0.5 N m margin
    assert m["torque_limit_violation_Nm"] == 0.0
    assert m["image_bound_violation_px"] == 0.0  # Eq. 27
    assert m["convergence_time_s"] is not None and m["convergence_time_s"] <= 1.0
    # the force is actually tracked: within 1 N of the command over the last second of it
    t, fn = log.t_s, log.normal_force_N
    window = (t >= 3.0) & (t < 3.8)
    assert abs(fn[window].mean() - 10.0) < 1.0


def test_classical_overshoots_and_violates_the_torque_limit(paper_runs) -> None:
    _, proposed = paper_runs["proposed"]
    _, classical = paper_runs["classical"]
    assert classical["force_overshoot_N"] > proposed["force_overshoot_N"] + 1.0
    assert classical["max_commanded_torque_Nm"] > 20.0
    assert classical["torque_limit_violation_Nm"] > 0.0


def test_pvfc_overshoots_more_and_converges_slower_than_proposed(paper_runs) -> None:
    _, proposed = paper_runs["proposed"]
    _, pvfc = paper_runs["pvfc"]
    assert pvfc["force_overshoot_N"] > proposed["force_overshoot_N"] + 1.0
    assert pvfc["convergence_time_s"] > proposed["convergence_time_s"]
    assert pvfc["torque_limit_violation_Nm"] == 0.0


def test_mpc_slack_events_name_their_families(paper_runs) -> None:
    for name in ("proposed", "classical"):
        log, m = paper_runs[name]
        assert m["slack_events"] == len(log.events)
        for event in log.events:
            assert event["kind"] == "mpc" and "t_s" in event
            assert all(value > 0.0 for value in event["active_slacks"].values())


@pytest.mark.parametrize("name", ["proposed", "classical", "pvfc", "ibvs"])
def test_every_controller_converges_on_the_ur5(ur5_scenario: Scenario, name: str) -> None:
    log = simulate(ur5_scenario, name, duration_s=1.5)
    m = compute_metrics(log, ur5_scenario)
    assert m["convergence_time_s"] is not None and m["convergence_time_s"] < 1.2, m
    assert m["torque_limit_violation_Nm"] == 0.0
    assert m["image_bound_violation_px"] == 0.0
