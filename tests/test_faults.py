"""Tests of the injected faults (vampc.sim.faults, the sensors, the loop, the controllers' hold)
and of the shipped fault scenario (issue 9, "Done when"; docs/reliability.md "Faults")."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from paper_case import Q_START, paper_context, paper_features

from vampc.analysis.metrics import compute_metrics
from vampc.controllers.base import ControllerContext, ControlOutput, Observation
from vampc.controllers.mpc.controller import MPCStep, ProposedMPC
from vampc.errors import ConfigError
from vampc.model.robot import RobotModel
from vampc.scenario.load import Scenario, load_scenario, shipped_scenarios
from vampc.sim.faults import CameraFaults, FeatureOcclusion, ForceSensorFaults, TimeWindow
from vampc.sim.loop import controller_context, simulate
from vampc.sim.sensors import CameraSensor, ForceSensor

#: Joint positions with the tool tip at x < 0: its image u = 1000 x / 2 < 0, outside the image.
Q_OUTSIDE = np.array([np.pi / 2 + 0.6, 0.0])


def frames(sensor: CameraSensor, n_steps: int, q_at: Any = None) -> list[tuple[int, Any]]:
    """Run the camera at 1 kHz for ``n_steps``; (step, features_px) of each delivered frame."""
    out = []
    for k in range(n_steps):
        q = Q_START if q_at is None else q_at(k)
        if sensor.sample(k * 1e-3, q):
            out.append((k, sensor.features_px.copy()))
    return out


# --------------------------------------------------------------------------------------------------
# Camera frame drops
# --------------------------------------------------------------------------------------------------


def test_random_drops_have_the_rate_and_follow_the_seed(two_link: RobotModel) -> None:
    features = paper_features(two_link)

    def delivered(seed: int, p: float = 0.5) -> list[int]:
        sensor = CameraSensor(features, faults=CameraFaults(drop_probability=p), drop_seed=seed)
        steps = [k for k, _ in frames(sensor, 40_000)]  # 2000 frames
        assert sensor.frames_taken == 2000
        assert sensor.frames_dropped == 2000 - len(steps)
        return steps

    a, b, c = delivered(5), delivered(5), delivered(6)
    assert a == b  # same seed, same drops
    assert a != c
    assert a[0] == 0  # the first frame always arrives
    # 1999 Bernoulli(0.5) draws: the delivered fraction is 0.5 +- 4 sigma (sigma = 0.011)
    assert abs((len(a) - 1) / 1999 - 0.5) < 0.045
    assert all(k % 20 == 0 for k in a)  # frames only at the frame times
    assert delivered(5, p=1.0) == [0]
    assert len(delivered(5, p=0.0)) == 2000


def test_drops_repeat_after_reset(two_link: RobotModel) -> None:
    sensor = CameraSensor(
        paper_features(two_link), faults=CameraFaults(drop_probability=0.3), drop_seed=1
    )
    first = [k for k, _ in frames(sensor, 2000)]
    sensor.reset()
    assert [k for k, _ in frames(sensor, 2000)] == first
    assert sensor.frames_dropped == 100 - len(first)


def test_drop_windows_drop_every_frame_inside(two_link: RobotModel) -> None:
    window = TimeWindow(0.1, 0.2)
    sensor = CameraSensor(paper_features(two_link), faults=CameraFaults(drop_windows=(window,)))
    steps = [k for k, _ in frames(sensor, 301)]
    assert steps == [k for k in range(0, 301, 20) if not 100 <= k < 200]
    assert sensor.frames_dropped == 5


def test_faults_off_change_nothing(two_link: RobotModel) -> None:
    features = paper_features(two_link)

    def run(faults: CameraFaults | None) -> list[Any]:
        sensor = CameraSensor(features, pixel_noise_std_px=0.5, seed=3, faults=faults)
        return frames(sensor, 1000, q_at=lambda k: Q_START + 1e-3 * k)

    plain, off = run(None), run(CameraFaults())
    assert [k for k, _ in plain] == [k for k, _ in off]
    for (_, x), (_, y) in zip(plain, off, strict=True):
        np.testing.assert_array_equal(x, y)


# --------------------------------------------------------------------------------------------------
# Camera latency
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("latency_s", [0.02, 0.04, 0.05])
def test_latency_delivers_older_frames(two_link: RobotModel, latency_s: float) -> None:
    """Frames captured every 20 ms arrive ``latency_s`` later (the first one at once)."""
    features = paper_features(two_link)
    sensor = CameraSensor(features, faults=CameraFaults(latency_s=latency_s))
    late_steps = round(1000 * latency_s)

    def q_at(k: int) -> np.ndarray:
        return Q_START + 1e-3 * k

    for k in range(201):
        new = sensor.sample(k * 1e-3, q_at(k))
        # frame j (captured at step 20 j) arrives at step 20 j + late_steps; frame 0 at step 0
        arrived = [20 * j for j in range(11) if j == 0 or 20 * j + late_steps <= k]
        captured = arrived[-1]
        assert new == (k == 0 or (k >= 20 + late_steps and (k - late_steps) % 20 == 0)), k
        assert sensor.frame_time_s == pytest.approx(captured * 1e-3), k
        np.testing.assert_array_equal(sensor.frame_q, q_at(captured))
        np.testing.assert_array_equal(sensor.features_px, features.features(q_at(captured)))
        if new and k > 0:
            assert k - captured == late_steps  # latency_s / 1 ms steps late, exactly


def test_latency_reaches_the_controller_with_the_capture_time(paper_scenario: Scenario) -> None:
    scenario = _variant(paper_scenario, faults={"camera": {"latency_s": 0.04}})
    calls = _record_observations(scenario, 0.1)
    new = [obs for obs in calls if obs.new_camera_frame]
    assert [round(obs.t_s, 6) for obs in new] == [0.0, 0.06, 0.08, 0.1]
    for obs in new[1:]:
        assert obs.camera_time_s == pytest.approx(obs.t_s - 0.04)
    # the joints of the capture, not of the arrival
    at = {round(obs.t_s, 6): obs.q for obs in calls}
    for obs in new:
        np.testing.assert_array_equal(obs.camera_q, at[round(obs.camera_time_s, 6)])


# --------------------------------------------------------------------------------------------------
# Feature loss
# --------------------------------------------------------------------------------------------------


def test_occluded_point_is_invalid_in_its_window(two_link: RobotModel) -> None:
    features = paper_features(two_link)
    occlusion = FeatureOcclusion(0, TimeWindow(0.1, 0.2))
    sensor = CameraSensor(features, faults=CameraFaults(occlusions=(occlusion,)))
    for k in range(241):
        q = Q_START + 1e-3 * k
        if sensor.sample(k * 1e-3, q):
            hidden = 100 <= k < 200
            assert sensor.features_valid.tolist() == [not hidden], k
            assert sensor.all_valid == (not hidden)
            seen_at = 80 if hidden else k  # pixels of the last frame that saw the point
            np.testing.assert_array_equal(
                sensor.features_px, features.features(Q_START + 1e-3 * seen_at)
            )


def test_point_outside_the_image_is_invalid_without_faults(two_link: RobotModel) -> None:
    features = paper_features(two_link)
    assert features.features(Q_OUTSIDE)[0] < 0.0  # u < 0: outside the 1280 x 720 image
    sensor = CameraSensor(features)
    assert sensor.sample(0.0, Q_START) and sensor.all_valid
    inside = sensor.features_px.copy()
    assert sensor.sample(0.02, Q_OUTSIDE)
    assert sensor.features_valid.tolist() == [False] and not sensor.all_valid
    np.testing.assert_array_equal(sensor.features_px, inside)  # held, not the outside pixels
    assert sensor.sample(0.04, Q_START) and sensor.all_valid


def test_occluding_a_point_that_does_not_exist_is_refused(write_scenario) -> None:
    path = write_scenario(
        {"faults": {"feature_occlusions": [{"point": 1, "start_s": 1.0, "end_s": 2.0}]}}
    )
    with pytest.raises(ConfigError, match="no feature point 1") as info:
        load_scenario(path)
    assert info.value.key == "faults.feature_occlusions.0.point"
    assert info.value.file == path.resolve()


@pytest.mark.parametrize(
    ("faults", "key", "match"),
    [
        ({"camera": {"drop_probability": 1.5}}, "faults.camera.drop_probability", r"\[0, 1\]"),
        ({"camera": {"drop_probability": -0.1}}, "faults.camera.drop_probability", r"\[0, 1\]"),
        ({"camera": {"latency_s": -0.01}}, "faults.camera.latency_s", ">= 0"),
        ({"camera": {"latency_s": math.nan}}, "faults.camera.latency_s", ">= 0"),
        (
            {"camera": {"drop_windows": [{"start_s": 2.0, "end_s": 1.0}]}},
            "faults.camera.drop_windows.0.end_s",
            "must be after start_s",
        ),
        (
            {"feature_occlusions": [{"point": -1, "start_s": 0.0, "end_s": 1.0}]},
            "faults.feature_occlusions.0.point",
            ">= 0",
        ),
        (
            {"force_sensor_dropouts": [{"start_s": 1.0, "end_s": 1.0}]},
            "faults.force_sensor_dropouts.0.end_s",
            "must be after start_s",
        ),
        ({"camera": {"drop_rate": 0.5}}, "faults.camera.drop_rate", "unknown key"),
    ],
)
def test_bad_fault_values_name_the_key(write_scenario, faults: Any, key: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match) as info:
        load_scenario(write_scenario({"faults": faults}))
    assert info.value.key == key


# --------------------------------------------------------------------------------------------------
# Force-sensor dropout
# --------------------------------------------------------------------------------------------------


def test_force_dropout_holds_the_sample_and_flags_it() -> None:
    sensor = ForceSensor(faults=ForceSensorFaults((TimeWindow(0.010, 0.020),)))
    assert sensor.has_dropouts
    for k in range(30):
        t = k * 1e-3
        f = sensor.sample(t, (float(k), 0.0, 0.0))
        inside = 10 <= k < 20
        assert sensor.stale == inside, k
        expected = 9.0 if inside else float(k)  # the last sample before the window is held
        assert f[0] == expected, k
        assert sensor.last_sample_time_s == pytest.approx(9e-3 if inside else t)


def test_force_dropout_at_the_start_still_takes_the_first_sample() -> None:
    sensor = ForceSensor(faults=ForceSensorFaults((TimeWindow(0.0, 0.005),)))
    assert sensor.sample(0.0, (1.0, 2.0, 3.0)).tolist() == [1.0, 2.0, 3.0]
    assert not sensor.stale
    assert sensor.sample(0.001, (5.0, 5.0, 5.0)).tolist() == [1.0, 2.0, 3.0]
    assert sensor.stale
    sensor.reset()
    assert not sensor.stale and sensor.last_sample_time_s is None
    assert not ForceSensor().has_dropouts


def test_force_dropout_reaches_the_controller_and_the_log(paper_scenario: Scenario) -> None:
    scenario = _variant(
        paper_scenario, faults={"force_sensor_dropouts": [{"start_s": 0.05, "end_s": 0.08}]}
    )
    calls = _record_observations(scenario, 0.1)
    for obs in calls:
        inside = 0.05 - 1e-9 <= obs.t_s < 0.08 - 1e-9
        assert obs.force_valid == (not inside), obs.t_s
        expected_time = 0.049 if inside else obs.t_s
        assert obs.force_time_s == pytest.approx(expected_time)
    log = simulate(scenario, "ibvs", duration_s=0.1)
    faults = [(round(e["t_s"], 6), e["fault"]) for e in log.events if e["kind"] == "fault"]
    assert faults == [(0.05, "force_sensor_dropout"), (0.08, "force_sensor_recovered")]


# --------------------------------------------------------------------------------------------------
# The controllers hold the last prediction on a missed frame
# --------------------------------------------------------------------------------------------------


def _observe(ctx: ControllerContext, t: float, q: np.ndarray, **kw: Any) -> Observation:
    values: dict[str, Any] = dict(
        t_s=t,
        q=q,
        dq=np.zeros(2),
        features_px=ctx.features.features(q),
        camera_time_s=t,
        new_camera_frame=True,
        force_world_N=np.zeros(3),
        desired_features_px=ctx.desired_features_at(t),
        desired_position_world=np.array([1.5, 0.4, 0.0]),
        force_command_N=0.0,
        force_direction_world=np.array([1.0, 0.0, 0.0]),
        phase="approach",
    )
    values.update(kw)
    return Observation(**values)


@pytest.mark.parametrize("fault", ["dropped", "late"])
def test_mpc_predicts_the_features_from_the_last_frame(two_link: RobotModel, fault: str) -> None:
    """A dropped frame (held) or a late one (captured at q0): the MPC's s0 is s(q1), the last
    frame moved to the current joints by the feature model, not the stale pixels."""
    ctx = paper_context(two_link)
    steps: list[MPCStep] = []
    mpc = ProposedMPC(ctx, on_step=steps.append)
    q0, q1 = Q_START.copy(), Q_START + np.array([0.02, -0.03])
    mpc.step(_observe(ctx, 0.0, q0))
    for k in range(1, 20):  # the held frame is not new between frames
        mpc.step(
            _observe(
                ctx,
                k * 1e-3,
                q0,
                features_px=ctx.features.features(q0),
                camera_time_s=0.0,
                new_camera_frame=False,
            )
        )
    held = ctx.features.features(q0)
    if fault == "dropped":  # no frame at 0.02 s: the one of t = 0 is still held
        obs = _observe(ctx, 0.02, q1, features_px=held, camera_time_s=0.0, new_camera_frame=False)
    else:  # the frame of t = 0 arrives now, 20 ms late, with the joints of its capture
        obs = _observe(ctx, 0.02, q1, features_px=held, camera_time_s=0.0, camera_q=q0)
    mpc.step(obs)
    assert len(steps) == 2
    np.testing.assert_allclose(steps[1].stage.features_px, ctx.features.features(q1), atol=1e-9)
    assert not np.allclose(held, ctx.features.features(q1), atol=1.0)


def test_ibvs_holds_the_prediction_on_a_dropped_frame(paper_scenario: Scenario) -> None:
    """ibvs servoes s + J_s (q - q_frame): a dropped frame gives the same torque as a fresh
    frame at the joints of the frame (to first order), not a frozen image error."""
    from vampc.controllers.ibvs import IBVSController

    ctx = controller_context(paper_scenario)
    ctrl = IBVSController(ctx)
    q0 = paper_scenario.initial_q.copy()
    q1 = q0 + np.array([1e-4, -1e-4])
    ctrl.step(_observe(ctx, 0.0, q0))
    held = ctrl.step(
        _observe(
            ctx,
            0.001,
            q1,
            features_px=ctx.features.features(q0),
            camera_time_s=0.0,
            new_camera_frame=False,
        )
    )
    ctrl.reset()
    fresh = ctrl.step(_observe(ctx, 0.001, q1))
    np.testing.assert_allclose(held.torque_Nm, fresh.torque_Nm, atol=1e-4)


def test_admittance_holds_its_offset_while_the_force_is_stale(two_link: RobotModel) -> None:
    from vampc.controllers.admittance import VisualAdmittance

    ctx = paper_context(two_link)
    adm = VisualAdmittance(ctx)
    obs = _observe(ctx, 2.5, Q_START, force_command_N=10.0, force_world_N=np.array([4.0, 0, 0]))
    for _ in range(5):
        adm.update(obs, 1e-3)
    offset, integral = adm.offset_px, adm.integral_Ns
    stale = dataclasses.replace(obs, force_valid=False, force_time_s=2.4)
    for _ in range(5):
        np.testing.assert_array_equal(adm.update(stale, 1e-3), offset)
    assert adm.integral_Ns == integral
    assert not np.array_equal(adm.update(obs, 1e-3), offset)


# --------------------------------------------------------------------------------------------------
# The shipped fault scenario ("Done when" of issue 9)
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fault_run() -> tuple[Scenario, Any, dict[str, Any]]:
    scenario = load_scenario("two_link_paper_faults")
    log = simulate(scenario, "proposed")
    return scenario, log, compute_metrics(log, scenario)


def test_the_fault_scenario_is_the_paper_scenario_with_the_faults() -> None:
    assert "two_link_paper_faults" in [p.stem for p in shipped_scenarios()]
    faults, paper = (
        load_scenario("two_link_paper_faults").config,
        load_scenario("two_link_paper").config,
    )
    assert faults.faults.camera.drop_probability == 0.5
    assert faults.camera.pixel_noise_std_px == 1.0
    (occlusion,) = faults.faults.feature_occlusions
    assert occlusion.end_s - occlusion.start_s == pytest.approx(0.2)
    interaction = next(ph for ph in paper.trajectory.phases if ph.name == "interaction")
    (segment,) = paper.force_command.segments
    assert interaction.start_s <= occlusion.start_s and occlusion.end_s <= interaction.end_s
    assert segment.start_s <= occlusion.start_s and occlusion.end_s <= segment.end_s
    # everything else is the paper scenario
    for name in (
        "robot",
        "initial_state",
        "features",
        "environment",
        "trajectory",
        "force_command",
        "controller",
        "simulation",
    ):
        assert getattr(faults, name) == getattr(paper, name), name
    assert dataclasses.replace(faults.camera, pixel_noise_std_px=0.0) == paper.camera


def test_faults_never_push_past_the_force_bound_nor_the_torque_limit(fault_run) -> None:
    scenario, log, m = fault_run
    delta_f = scenario.controller_params("proposed")["force_tolerance_N"]
    # never past the torque limit: commanded, not only applied
    assert np.all(np.abs(log.tau_cmd_Nm) <= log.torque_limit_Nm[None, :])
    assert m["torque_limit_violation_Nm"] == 0.0
    # never past F_d + delta_f while a force is commanded, nor past max F_d + delta_f ever, to
    # within the residue between the MPC times: the force rows hold at those times, and the
    # force along one 20 ms segment of the plan can peak between two of them (measured on this
    # case: 0.8 mN with seed 0 and 3.4 mN with seed 2 before the braking reserve of docs/mpc.md,
    # 6.4 mN with seed 0 after it, as the approach and so the contact history changed)
    assert m["force_overshoot_N"] <= delta_f + 1e-2
    assert m["peak_normal_force_N"] <= 10.0 + delta_f + 1e-2
    assert m["fault_events"]["camera_frame_dropped"] > 100  # about half of the 250 frames


def test_the_occlusion_ends_in_the_controlled_stop(fault_run) -> None:
    scenario, log, m = fault_run
    (occlusion,) = scenario.config.faults.feature_occlusions
    stop = m["controlled_stop"]
    # the first frame that arrives in the occlusion reports the point lost and stops the run
    assert occlusion.start_s <= stop["time_s"] < occlusion.end_s
    assert "feature point(s) [0] lost" in stop["reason"]
    (event,) = [e for e in log.events if e["kind"] == "controlled_stop"]
    assert event["t_s"] == stop["time_s"]
    lost = [e for e in log.events if e["kind"] == "fault" and e["fault"] == "feature_lost"]
    assert lost[0]["t_s"] == stop["time_s"]
    # after the stop: no push (the force only falls), at rest, holding gravity
    after = log.t_s >= stop["time_s"]
    fn = log.normal_force_N[after]
    assert np.all(fn <= fn[0] + 1e-9)
    assert fn[-1] == 0.0
    np.testing.assert_allclose(log.dq[-1], 0.0, atol=1e-6)
    gravity = scenario.robot.gravity_torque(log.q[-1])
    np.testing.assert_allclose(log.tau_cmd_Nm[-1], gravity, atol=1e-6)
    assert m["joint_position_limit_violation_rad"] == 0.0
    assert m["joint_velocity_limit_violation_rad_s"] == 0.0


def test_the_fault_run_is_deterministic(fault_run) -> None:
    scenario, log, _ = fault_run
    again = simulate(scenario, "proposed", duration_s=3.1)
    n = again.n_steps

    # the same drops, losses and stop; the trajectory equal to the summation-order noise of
    # the solver (docs/reliability.md)
    def faults_and_stop(events: list[dict[str, Any]]) -> list[dict[str, Any]]:
        return [e for e in events if e["kind"] != "mpc" and e["t_s"] <= again.t_s[-1]]

    assert faults_and_stop(again.events) == faults_and_stop(log.events)
    np.testing.assert_allclose(again.tau_cmd_Nm, log.tau_cmd_Nm[:n], rtol=0, atol=1e-6)


# --------------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------------


def _variant(scenario: Scenario, **sections: Any) -> Scenario:
    """``scenario`` with some top-level sections replaced (mappings, validated as YAML would)."""
    from vampc.scenario.load import scenario_from_config
    from vampc.scenario.schema import parse_scenario_dict

    data = dataclasses.asdict(scenario.config)  # type: ignore[call-overload]
    data.update(sections)
    return scenario_from_config(parse_scenario_dict(data), scenario.path)


def _record_observations(scenario: Scenario, duration_s: float) -> list[Observation]:
    """The observations a gravity-compensating controller receives over ``duration_s``."""
    from vampc.controllers.base import Controller

    calls: list[Observation] = []

    @dataclasses.dataclass(frozen=True)
    class _NoParams:
        pass

    class Recorder(Controller):
        name = "recorder-test"
        Params = _NoParams

        def step(self, obs: Observation) -> ControlOutput:
            calls.append(obs)
            return ControlOutput(torque_Nm=self.context.robot.gravity_torque(obs.q))

    simulate(scenario, Recorder(controller_context(scenario)), duration_s=duration_s)
    return calls
