"""Tests of vampc.controllers.safety: the safe set, the controlled stop and its supervisor, in
isolation and in the closed loop (docs/reliability.md "Faults")."""

from __future__ import annotations

import dataclasses
import re
from typing import Any

import numpy as np
import pytest
from paper_case import Q_START, paper_context

from vampc.analysis.metrics import compute_metrics
from vampc.controllers.base import (
    STOP_REQUEST,
    Controller,
    ControllerContext,
    ControlOutput,
    Observation,
)
from vampc.controllers.safety import (
    SafetyLimits,
    SafetySupervisor,
    default_force_limit_N,
    safe_set_violation,
    stop_torque,
)
from vampc.errors import ConfigError
from vampc.model.references import ForceCommand
from vampc.model.robot import RobotModel
from vampc.scenario.load import Scenario, load_scenario
from vampc.sim.loop import controller_context, simulate


@pytest.fixture(scope="module")
def context(two_link: RobotModel) -> ControllerContext:
    return paper_context(two_link)


@pytest.fixture(scope="module")
def limits(context: ControllerContext) -> SafetyLimits:
    return SafetyLimits.from_context(context, force_limit_N=15.0, force_stale_limit_s=0.1)


def observe(q: Any = Q_START, dq: Any = (0.0, 0.0), **kw: Any) -> Observation:
    values: dict[str, Any] = dict(
        t_s=1.0,
        q=np.asarray(q, dtype=float),
        dq=np.asarray(dq, dtype=float),
        features_px=np.array([650.0, 433.0]),
        camera_time_s=1.0,
        new_camera_frame=True,
        force_world_N=np.zeros(3),
        desired_features_px=np.array([750.0, 200.0]),
        desired_position_world=np.array([1.5, 0.4, 0.0]),
        force_command_N=10.0,
        force_direction_world=np.array([1.0, 0.0, 0.0]),
        phase="interaction",
    )
    values.update(kw)
    return Observation(**values)


# --------------------------------------------------------------------------------------------------
# The safe set
# --------------------------------------------------------------------------------------------------


def test_inside_the_safe_set(limits: SafetyLimits) -> None:
    assert safe_set_violation(observe(), limits) is None
    edge = observe(q=(np.pi, -np.pi), dq=(10.0, -10.0), force_world_N=np.array([15.0, 0, 0]))
    assert safe_set_violation(edge, limits) is None  # the limits themselves are inside
    valid = observe(features_valid=np.array([True]))
    assert safe_set_violation(valid, limits) is None
    recent = observe(force_valid=False, force_time_s=0.95)  # stale for 50 ms < 100 ms
    assert safe_set_violation(recent, limits) is None


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"features_valid": np.array([False])}, r"feature point\(s\) \[0\] lost"),
        ({"q": (3.2, 0.0)}, r"joint 0 position 3\.2 rad outside its limits \[-3\.142, 3\.142\]"),
        ({"q": (0.0, -3.2)}, "joint 1 position -3.2 rad outside"),
        ({"dq": (0.0, 10.5)}, "joint 1 velocity 10.5 rad/s beyond its limit 10 rad/s"),
        ({"force_world_N": np.array([12.0, 9.1, 0.0])}, "measured force 15.06 N above"),
        ({"force_world_N": np.array([16.0, 0.0, 0.0])}, "force 16 N above the safety limit 15"),
        ({"force_valid": False, "force_time_s": 0.85}, "force sensor stale for 0.15 s"),
    ],
)
def test_outside_the_safe_set(limits: SafetyLimits, kw: dict[str, Any], match: str) -> None:
    reason = safe_set_violation(observe(**kw), limits)
    assert reason is not None and re.search(match, reason), reason


def test_default_force_limit() -> None:
    assert default_force_limit_N(ForceCommand((1, 0, 0), [(2.0, 4.0, 10.0)])) == 200.0
    assert default_force_limit_N(ForceCommand((1, 0, 0), [(2.0, 4.0, 30.0)])) == 600.0
    assert default_force_limit_N(ForceCommand((1, 0, 0), [])) == 200.0


def test_limits_are_checked(context: ControllerContext) -> None:
    with pytest.raises(ConfigError, match="must be > 0") as info:
        SafetyLimits.from_context(context, force_limit_N=0.0)
    assert info.value.key == "safety.force_limit_N"
    with pytest.raises(ConfigError) as info:
        SafetyLimits.from_context(context, brake_rate_per_s=-1.0)
    assert info.value.key == "safety.brake_rate_per_s"


def test_the_scenario_sets_the_limits(write_scenario) -> None:
    scenario = load_scenario(write_scenario({"safety": {"force_limit_N": 12.5}}))
    assert scenario.config.safety.force_limit_N == 12.5
    with pytest.raises(ConfigError, match="finite number > 0") as info:
        load_scenario(write_scenario({"safety": {"force_limit_N": -1.0}}))
    assert info.value.key == "safety.force_limit_N"
    default = load_scenario(write_scenario({}))
    assert default.config.safety.force_limit_N is None  # max(200 N, 20 max F_d)


# --------------------------------------------------------------------------------------------------
# The stop torque
# --------------------------------------------------------------------------------------------------


def test_stop_torque_at_rest_is_gravity(context: ControllerContext, limits: SafetyLimits) -> None:
    q = np.array([0.7, -1.1])
    tau = stop_torque(context, limits, q, np.zeros(2))
    np.testing.assert_allclose(tau, context.robot.gravity_torque(q), atol=1e-12)


def test_stop_torque_brakes_within_the_limits(
    context: ControllerContext, limits: SafetyLimits
) -> None:
    q, dq = np.array([0.7, -1.1]), np.array([3.0, -8.0])
    tau = stop_torque(context, limits, q, dq)
    assert np.all(np.abs(tau) <= context.torque_limit_Nm)
    # it decelerates: the unconstrained plant's acceleration opposes the velocity
    ddq = context.robot.forward_dynamics(q, dq, tau)
    assert np.all(ddq * dq < 0.0)
    # a slow motion: ddq = -k dq exactly (within the torque limits)
    slow = np.array([0.1, -0.2])
    ddq = context.robot.forward_dynamics(q, slow, stop_torque(context, limits, q, slow))
    np.testing.assert_allclose(ddq, -limits.brake_rate_per_s * slow, atol=1e-9)


# --------------------------------------------------------------------------------------------------
# The supervisor
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _NoParams:
    pass


class Pushing(Controller):
    """A test controller: a constant torque; counts its calls."""

    name = "pushing-test"
    Params = _NoParams

    def __init__(self, context: ControllerContext, torque: Any) -> None:
        super().__init__(context)
        self.torque = np.asarray(torque, dtype=float)
        self.calls = 0
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def step(self, obs: Observation) -> ControlOutput:
        self.calls += 1
        return ControlOutput(torque_Nm=self.torque.copy(), info={"pushing": True})


def test_supervisor_passes_the_controller_through_then_latches(
    context: ControllerContext, limits: SafetyLimits
) -> None:
    inner = Pushing(context, [5.0, 5.0])
    sup = SafetySupervisor(inner, limits)
    assert (sup.name, sup.rate_Hz) == ("pushing-test", inner.rate_Hz)
    out = sup.step(observe())
    assert out.info == {"pushing": True} and inner.calls == 1 and not sup.stopped
    stop = sup.step(observe(t_s=1.5, dq=(11.0, 0.0)))
    assert inner.calls == 1 and sup.stopped and sup.stop_time_s == 1.5
    assert stop.info["events"]["kind"] == "controlled_stop"
    assert stop.info["events"]["reason"] == sup.stop_reason
    assert sup.stop_reason.startswith("joint 0 velocity 11 rad/s")
    # latched: back inside the safe set it keeps stopping, and reports the stop only once
    again = sup.step(observe(t_s=1.6))
    assert inner.calls == 1 and "events" not in again.info and again.info["controlled_stop"]
    np.testing.assert_allclose(again.torque_Nm, context.robot.gravity_torque(Q_START))
    sup.reset()
    assert not sup.stopped and sup.stop_reason is None and inner.resets == 1
    sup.step(observe())
    assert inner.calls == 2


class Asking(Pushing):
    """A test controller that asks for the stop at its second call."""

    def step(self, obs: Observation) -> ControlOutput:
        out = super().step(obs)
        if self.calls == 2:
            return ControlOutput(torque_Nm=out.torque_Nm, info={STOP_REQUEST: "asked at call 2"})
        return out


def test_a_controller_can_ask_for_the_stop(
    context: ControllerContext, limits: SafetyLimits
) -> None:
    inner = Asking(context, [5.0, 5.0])
    sup = SafetySupervisor(inner, limits)
    assert not sup.step(observe()).info.get("controlled_stop") and not sup.stopped
    stop = sup.step(observe(t_s=0.5))  # inside the safe set, but asked for
    assert sup.stopped and sup.stop_time_s == 0.5 and sup.stop_reason == "asked at call 2"
    assert stop.info["events"] == {"kind": "controlled_stop", "reason": "asked at call 2"}
    np.testing.assert_allclose(stop.torque_Nm, context.robot.gravity_torque(Q_START))
    sup.step(observe(t_s=0.6))
    assert inner.calls == 2  # latched: not called again


def _scripted_run(scenario: Scenario, torque: Any, duration_s: float) -> Any:
    return simulate(scenario, Pushing(controller_context(scenario), torque), duration_s=duration_s)


def test_runaway_torque_ends_in_a_stop_at_rest_holding_gravity(paper_scenario: Scenario) -> None:
    """500 N m (clipped to 20) spins joint 1 up to its 10 rad/s limit at 43 ms; the stop brakes
    it within the torque limits and holds the arm at rest with gravity compensation."""
    log = _scripted_run(paper_scenario, [500.0, -300.0], 2.0)
    m = compute_metrics(log, paper_scenario)
    stop = m["controlled_stop"]
    assert stop["time_s"] == pytest.approx(0.043)
    assert "joint 1 velocity" in stop["reason"]
    after = log.t_s >= stop["time_s"]
    assert np.all(np.abs(log.tau_cmd_Nm[after]) <= log.torque_limit_Nm[None, :])
    speed = np.abs(log.dq[after]).max(axis=1)
    assert speed[-1] < 1e-6 < speed[0]
    np.testing.assert_allclose(
        log.tau_cmd_Nm[-1], paper_scenario.robot.gravity_torque(log.q[-1]), atol=1e-5
    )
    assert m["joint_velocity_limit_violation_rad_s"] > 0.0  # the excess that triggered it
    assert m["joint_velocity_limit_violation_rad_s"] < 0.1
    assert m["joint_position_limit_violation_rad"] == 0.0


def test_a_force_above_the_limit_stops_without_pushing(write_scenario) -> None:
    """``proposed`` with a 6 N safety limit below its 10 N command: the stop releases the wall."""
    scenario = load_scenario(write_scenario({"safety": {"force_limit_N": 6.0}}))
    log = simulate(scenario, "proposed", duration_s=3.0)
    stop = compute_metrics(log, scenario)["controlled_stop"]
    assert stop is not None and "above the safety limit 6 N" in stop["reason"]
    assert 2.0 < stop["time_s"] < 3.0
    after = log.t_s >= stop["time_s"]
    fn = log.normal_force_N[after]
    assert np.all(fn <= fn[0] + 1e-9)  # no contact force growth
    assert fn[-1] == 0.0  # backed off the wall
    assert np.all(np.abs(log.tau_cmd_Nm[after]) <= log.torque_limit_Nm[None, :])


def test_a_long_force_dropout_stops(write_scenario) -> None:
    dropout = [{"start_s": 2.5, "end_s": 3.0}]
    path = write_scenario({"faults": {"force_sensor_dropouts": dropout}})
    scenario = load_scenario(path)
    log = simulate(scenario, "proposed", duration_s=2.8)
    stop = compute_metrics(log, scenario)["controlled_stop"]
    assert stop is not None and stop["reason"].startswith("force sensor stale")
    # the first call with the last sample (2.499 s) more than 0.1 s old
    assert stop["time_s"] == pytest.approx(2.6, abs=1.5e-3)
    path = write_scenario({"faults": {"force_sensor_dropouts": [{"start_s": 2.5, "end_s": 2.55}]}})
    short = simulate(load_scenario(path), "proposed", duration_s=2.8)
    assert compute_metrics(short, scenario)["controlled_stop"] is None  # tolerated


def test_shipped_runs_stay_inside_the_safe_set(paper_scenario: Scenario) -> None:
    """Without faults nothing stops: the classical MPC's 110 N impact is under the default."""
    log = simulate(paper_scenario, "classical", duration_s=2.5)
    m = compute_metrics(log, paper_scenario)
    assert m["peak_normal_force_N"] > 50.0  # the impact overshoot of Section 5
    assert m["controlled_stop"] is None and m["fault_events"] == {}
