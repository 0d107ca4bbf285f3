"""Tests of vampc.sim.loop: determinism, multi-rate sensors, saturation, divergence, the log."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from vampc.analysis.metrics import compute_metrics
from vampc.controllers.base import (
    CONTROLLERS,
    Controller,
    ControllerContext,
    ControlOutput,
    Observation,
)
from vampc.errors import ConfigError, ControllerError, SimulationError, VampcError
from vampc.scenario.load import Scenario, load_scenario
from vampc.sim.loop import (
    Log,
    SimulationFailed,
    SimulationInterrupted,
    build_controller,
    controller_context,
    simulate,
)
from vampc.sim.plant import PinocchioPlant

REPO_ROOT = Path(__file__).resolve().parents[1]
TWO_LINK_URDF = REPO_ROOT / "robots" / "two_link" / "two_link.urdf"
SHORT_S = 0.3


# --------------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _NoParams:
    pass


class ScriptedController(Controller):
    """A test controller (not registered): torque = fn(obs, context); records every call."""

    name = "scripted-test"
    Params = _NoParams

    def __init__(
        self,
        context: ControllerContext,
        torque: Callable[[Observation, ControllerContext], Any],
        rate_Hz: float | None = None,
    ) -> None:
        super().__init__(context)
        self._torque = torque
        if rate_Hz is not None:
            self.rate_Hz = rate_Hz
        self.calls: list[Observation] = []

    def reset(self) -> None:
        self.calls = []

    def step(self, obs: Observation) -> ControlOutput:
        self.calls.append(obs)
        return ControlOutput(torque_Nm=np.asarray(self._torque(obs, self.context), dtype=float))


def scripted(scenario: Scenario, torque: Callable[..., Any], **kw: Any) -> ScriptedController:
    return ScriptedController(controller_context(scenario), torque, **kw)


def gravity_compensation(obs: Observation, ctx: ControllerContext) -> np.ndarray:
    return ctx.robot.gravity_torque(obs.q)


def constant(value: Any) -> Callable[..., np.ndarray]:
    arr = np.asarray(value, dtype=float)
    return lambda obs, ctx: arr.copy()


def write_paper_variant(folder: Path, name: str, overrides: dict[str, Any]) -> Path:
    """A copy of the paper scenario with dotted ``overrides`` set (for module-scoped fixtures;
    tests use the ``write_scenario`` fixture)."""
    data = yaml.safe_load((REPO_ROOT / "scenarios" / "two_link_paper.yaml").read_text())
    data["robot"]["urdf"] = str(TWO_LINK_URDF)
    for dotted, value in overrides.items():
        node = data
        *parents, last = dotted.split(".")
        for part in parents:
            node = node[int(part)] if isinstance(node, list) else node.setdefault(part, {})
        node[int(last) if isinstance(node, list) else last] = value
    path = folder / name
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


LOG_ARRAYS = [
    f.name
    for f in dataclasses.fields(Log)
    if f.name
    not in (
        "scenario",
        "controller",
        "solve_ms",
        "wall_time_s",
        "events",
        "status",
        "reason",
        "stopped_at_s",
    )
]


def assert_logs_bit_identical(a: Log, b: Log) -> None:
    assert (a.scenario, a.controller) == (b.scenario, b.controller)
    assert (a.status, a.reason, a.stopped_at_s) == (b.status, b.reason, b.stopped_at_s)
    for name in LOG_ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        assert x.dtype == y.dtype, name
        if x.dtype.kind == "f":
            assert x.tobytes() == y.tobytes(), f"{name} differs"
        else:
            assert np.array_equal(x, y), f"{name} differs"
    assert a.solve_ms == b.solve_ms
    assert a.events == b.events


@pytest.fixture(scope="module")
def ibvs_log(paper_scenario: Scenario) -> Log:
    return simulate(paper_scenario, "ibvs", duration_s=SHORT_S)


@pytest.fixture(scope="module")
def noisy_scenarios(tmp_path_factory: pytest.TempPathFactory) -> tuple[Scenario, Scenario]:
    """The paper scenario with pixel and force noise, seeds 7 and 8."""
    folder = tmp_path_factory.mktemp("noisy")
    noise = {"camera.pixel_noise_std_px": 0.5, "force_sensor.noise_std_N": 0.2}
    a = write_paper_variant(folder, "seed7.yaml", {**noise, "simulation.seed": 7})
    b = write_paper_variant(folder, "seed8.yaml", {**noise, "simulation.seed": 8})
    return load_scenario(a), load_scenario(b)


@pytest.fixture(scope="module")
def noisy_log(noisy_scenarios: tuple[Scenario, Scenario]) -> Log:
    return simulate(noisy_scenarios[0], "ibvs", duration_s=SHORT_S)


# --------------------------------------------------------------------------------------------------
# The log
# --------------------------------------------------------------------------------------------------


def test_log_layout(ibvs_log: Log, paper_scenario: Scenario) -> None:
    log = ibvs_log
    n_steps = round(SHORT_S * 1000) + 1
    assert log.n_steps == n_steps
    assert (log.scenario, log.controller) == ("two_link_paper", "ibvs")
    np.testing.assert_array_equal(log.t_s, np.arange(n_steps) * 1e-3)
    for name, width in [
        ("q", 2),
        ("dq", 2),
        ("tau_Nm", 2),
        ("tau_cmd_Nm", 2),
        ("force_world_N", 3),
        ("force_measured_N", 3),
        ("position_world", 3),
        ("desired_position_world", 3),
        ("features_px", 2),
        ("desired_features_px", 2),
        ("reference_features_px", 2),
        ("true_features_px", 2),
    ]:
        assert getattr(log, name).shape == (n_steps, width), name
        assert np.all(np.isfinite(getattr(log, name))), name
    assert log.force_command_N.shape == (n_steps,)
    assert log.phase.shape == (n_steps,)
    assert set(log.phase.tolist()) == {"approach"}
    np.testing.assert_array_equal(log.q[0], paper_scenario.initial_q)
    np.testing.assert_array_equal(log.dq[0], paper_scenario.initial_dq)
    np.testing.assert_allclose(log.position_world[0], [1.3, 0.8660254, 0.0], atol=1e-7)
    np.testing.assert_array_equal(log.features_px[0], paper_scenario.features(log.q[0]))
    np.testing.assert_array_equal(log.desired_features_px[0], [750.0, 200.0])
    np.testing.assert_array_equal(log.torque_limit_Nm, [20.0, 20.0])
    assert log.wall_time_s > 0
    assert log.solve_ms == []  # ibvs solves nothing


def test_semi_implicit_euler(ibvs_log: Log) -> None:
    """dq += dt ddq; q += dt dq (the new dq): q[i+1] = q[i] + dt dq[i+1] exactly."""
    dt = 1e-3
    np.testing.assert_array_equal(ibvs_log.q[1:], ibvs_log.q[:-1] + dt * ibvs_log.dq[1:])


def test_csv_header_and_data(ibvs_log: Log, tmp_path: Path) -> None:
    path = tmp_path / "trajectory.csv"
    ibvs_log.write_csv(path)
    header = path.read_text(encoding="utf-8").splitlines()[0]
    expected = [
        *("t", "q_0", "q_1", "dq_0", "dq_1", "tau_0", "tau_1", "tau_cmd_0", "tau_cmd_1"),
        *("f_x", "f_y", "f_z", "fd", "p_x", "p_y", "p_z"),
        *("s_0", "s_1", "sd_0", "sd_1", "sr_0", "sr_1"),
    ]
    assert header.split(",") == expected
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    assert data.shape == (ibvs_log.n_steps, len(expected))
    col = {name: j for j, name in enumerate(expected)}
    np.testing.assert_allclose(data[:, col["t"]], ibvs_log.t_s, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(data[:, col["q_1"]], ibvs_log.q[:, 1], rtol=1e-9)
    np.testing.assert_allclose(data[:, col["tau_cmd_0"]], ibvs_log.tau_cmd_Nm[:, 0], rtol=1e-9)
    np.testing.assert_allclose(data[:, col["p_y"]], ibvs_log.position_world[:, 1], rtol=1e-9)
    np.testing.assert_allclose(data[:, col["sd_1"]], ibvs_log.desired_features_px[:, 1])
    np.testing.assert_allclose(data[:, col["fd"]], ibvs_log.force_command_N)


def test_csv_header_spatial_robot(ur5_scenario: Scenario, tmp_path: Path) -> None:
    log = simulate(ur5_scenario, scripted(ur5_scenario, gravity_compensation), duration_s=0.01)
    names, data = log.columns()
    n, m = 6, 8
    expected = ["t"]
    for prefix in ("q", "dq", "tau", "tau_cmd"):
        expected += [f"{prefix}_{i}" for i in range(n)]
    expected += ["f_x", "f_y", "f_z", "fd", "p_x", "p_y", "p_z"]
    for prefix in ("s", "sd", "sr"):
        expected += [f"{prefix}_{j}" for j in range(m)]
    assert names == expected
    assert data.shape == (log.n_steps, len(expected))
    log.write_csv(tmp_path / "ur5.csv")
    header = (tmp_path / "ur5.csv").read_text().splitlines()[0]
    assert header.split(",") == expected


# --------------------------------------------------------------------------------------------------
# Determinism
# --------------------------------------------------------------------------------------------------


def test_same_scenario_same_log(paper_scenario: Scenario, ibvs_log: Log) -> None:
    again = simulate(paper_scenario, "ibvs", duration_s=SHORT_S)
    assert_logs_bit_identical(ibvs_log, again)
    reloaded = load_scenario(paper_scenario.path)
    assert_logs_bit_identical(ibvs_log, simulate(reloaded, "ibvs", duration_s=SHORT_S))


def test_noise_is_seeded(noisy_scenarios: tuple[Scenario, Scenario], noisy_log: Log) -> None:
    seed7, seed8 = noisy_scenarios
    assert_logs_bit_identical(noisy_log, simulate(seed7, "ibvs", duration_s=SHORT_S))
    other = simulate(seed8, "ibvs", duration_s=SHORT_S)
    assert not np.array_equal(other.features_px, noisy_log.features_px)
    assert not np.array_equal(other.force_measured_N, noisy_log.force_measured_N)
    assert not np.array_equal(other.tau_cmd_Nm, noisy_log.tau_cmd_Nm)
    # the first joint state is the same: only the noise differs
    np.testing.assert_array_equal(other.q[0], noisy_log.q[0])


def test_noise_is_applied(noisy_log: Log) -> None:
    frames = np.arange(0, noisy_log.n_steps, 20)
    pixel_noise = (noisy_log.features_px - noisy_log.true_features_px)[frames]
    assert 0.25 < pixel_noise.std() < 1.0  # sigma = 0.5 px, 16 frames x 2 coordinates
    force_noise = noisy_log.force_measured_N - noisy_log.force_world_N
    assert 0.15 < force_noise.std() < 0.25  # sigma = 0.2 N, 301 x 3 samples
    # the metrics use the noise-free features
    assert np.all(np.isfinite(noisy_log.true_features_px))


def test_noise_free_run_measures_the_truth(ibvs_log: Log) -> None:
    np.testing.assert_array_equal(ibvs_log.force_measured_N, ibvs_log.force_world_N)


# --------------------------------------------------------------------------------------------------
# Multi-rate: camera frames held, controller at its rate
# --------------------------------------------------------------------------------------------------


def test_camera_frames_are_held_for_20_ms(ibvs_log: Log) -> None:
    s = ibvs_log.features_px
    changes = np.flatnonzero(np.any(s[1:] != s[:-1], axis=1)) + 1
    np.testing.assert_array_equal(changes, np.arange(20, ibvs_log.n_steps, 20))
    frames = np.arange(0, ibvs_log.n_steps, 20)
    np.testing.assert_array_equal(s[frames], ibvs_log.true_features_px[frames])
    # between frames the true features move while the measurement is held
    assert np.all(ibvs_log.true_features_px[19] != s[19])


@pytest.mark.parametrize("frame_rate_Hz", [50.0, 25.0])
def test_controller_sees_camera_time_and_new_frames(
    paper_scenario: Scenario, write_scenario, frame_rate_Hz: float
) -> None:
    scenario = paper_scenario
    if frame_rate_Hz != 50.0:
        path = write_scenario({"camera.frame_rate_Hz": frame_rate_Hz})
        scenario = load_scenario(path)
    ctrl = scripted(scenario, gravity_compensation)
    simulate(scenario, ctrl, duration_s=0.1)
    period_steps = round(1000 / frame_rate_Hz)
    assert len(ctrl.calls) == 101
    for i, obs in enumerate(ctrl.calls):
        assert obs.t_s == pytest.approx(i * 1e-3, abs=1e-12)
        assert obs.new_camera_frame == (i % period_steps == 0), i
        assert obs.camera_time_s == pytest.approx((i // period_steps) * period_steps * 1e-3)


@pytest.mark.parametrize(("rate_Hz", "period_steps"), [(1000.0, 1), (250.0, 4), (100.0, 10)])
def test_controller_called_at_its_rate(
    paper_scenario: Scenario, rate_Hz: float, period_steps: int
) -> None:
    def torque(obs: Observation, ctx: ControllerContext) -> np.ndarray:
        return ctx.robot.gravity_torque(obs.q) + np.array([obs.t_s, 0.0])

    ctrl = scripted(paper_scenario, torque, rate_Hz=rate_Hz)
    log = simulate(paper_scenario, ctrl, duration_s=0.1)
    times = np.array([obs.t_s for obs in ctrl.calls])
    np.testing.assert_allclose(times, np.arange(0, 101, period_steps) * 1e-3, atol=1e-12)
    # the command is held between calls: tau_cmd_0 - G_0 is the time of the last call
    last_call = (np.arange(log.n_steps) // period_steps) * period_steps * 1e-3
    gravity_at_call = np.array(
        [
            ctrl.context.robot.gravity_torque(log.q[(i // period_steps) * period_steps])[0]
            for i in range(log.n_steps)
        ]
    )
    np.testing.assert_allclose(log.tau_cmd_Nm[:, 0] - gravity_at_call, last_call, atol=1e-9)


@pytest.mark.parametrize("rate_Hz", [5000.0, 300.0])
def test_controller_rate_must_divide_the_plant_rate(
    paper_scenario: Scenario, rate_Hz: float
) -> None:
    ctrl = scripted(paper_scenario, gravity_compensation, rate_Hz=rate_Hz)
    with pytest.raises(ControllerError, match="rate_Hz"):
        simulate(paper_scenario, ctrl, duration_s=0.02)


@pytest.mark.parametrize("rate_Hz", [0.0, -10.0, math.nan])
def test_bad_controller_rate_is_refused(paper_scenario: Scenario, rate_Hz: float) -> None:
    ctrl = scripted(paper_scenario, gravity_compensation, rate_Hz=rate_Hz)
    with pytest.raises(VampcError):
        simulate(paper_scenario, ctrl, duration_s=0.01)


def test_test_controller_is_not_registered() -> None:
    assert "scripted-test" not in CONTROLLERS


# --------------------------------------------------------------------------------------------------
# Actuator saturation
# --------------------------------------------------------------------------------------------------


def test_applied_torque_is_the_clipped_command(ibvs_log: Log) -> None:
    lim = ibvs_log.torque_limit_Nm
    np.testing.assert_array_equal(ibvs_log.tau_Nm, np.clip(ibvs_log.tau_cmd_Nm, -lim, lim))


def test_huge_torques_are_clipped_in_tau_not_in_tau_cmd(paper_scenario: Scenario) -> None:
    # 40 ms: joint 1 stays under its 10 rad/s limit (at 43 ms the controlled stop takes over,
    # tests/test_safety.py)
    ctrl = scripted(paper_scenario, constant([500.0, -300.0]))
    log = simulate(paper_scenario, ctrl, duration_s=0.04)
    assert log.events == []
    np.testing.assert_array_equal(log.tau_cmd_Nm, np.tile([500.0, -300.0], (log.n_steps, 1)))
    np.testing.assert_array_equal(log.tau_Nm, np.tile([20.0, -20.0], (log.n_steps, 1)))
    metrics = compute_metrics(log, paper_scenario)
    assert metrics["max_commanded_torque_Nm"] == 500.0
    assert metrics["torque_limit_violation_Nm"] == 480.0


def test_partly_saturated_command(paper_scenario: Scenario) -> None:
    ctrl = scripted(paper_scenario, constant([5.0, -300.0]))
    log = simulate(paper_scenario, ctrl, duration_s=0.01)
    np.testing.assert_array_equal(log.tau_Nm, np.tile([5.0, -20.0], (log.n_steps, 1)))


def test_saturated_torque_drives_the_plant(paper_scenario: Scenario) -> None:
    """The plant moves with the clipped torque: same motion for 500 N m and for 20 N m."""
    big = simulate(
        paper_scenario, scripted(paper_scenario, constant([500.0, 0.0])), duration_s=0.05
    )
    lim = simulate(paper_scenario, scripted(paper_scenario, constant([20.0, 0.0])), duration_s=0.05)
    np.testing.assert_array_equal(big.q, lim.q)


# --------------------------------------------------------------------------------------------------
# Contact force in the log
# --------------------------------------------------------------------------------------------------


def test_contact_force_and_sensor_bias(write_scenario) -> None:
    """A wall at x = 1.29 m: the tip (x = 1.3 m) starts 10 mm inside, f = K d along +x."""
    path = write_scenario(
        {
            "environment.planes.0.point_world_m": [1.29, 0.0, 0.0],
            "environment.planes.0.damping_Ns_per_m": 0.0,
            "force_sensor.bias_N": [1.0, 2.0, 3.0],
        },
    )
    scenario = load_scenario(path)
    log = simulate(scenario, scripted(scenario, gravity_compensation), duration_s=0.005)
    np.testing.assert_allclose(log.force_world_N[0], [100.0, 0.0, 0.0], rtol=1e-9)
    assert log.normal_force_N[0] == pytest.approx(100.0)
    np.testing.assert_allclose(log.force_measured_N, log.force_world_N + np.array([1.0, 2.0, 3.0]))
    # the wall pushes the tool back: it moves towards -x
    assert log.position_world[-1, 0] < log.position_world[0, 0]


# --------------------------------------------------------------------------------------------------
# Divergence and broken controllers
# --------------------------------------------------------------------------------------------------


def test_nan_torque_raises_simulation_error(paper_scenario: Scenario) -> None:
    def torque(obs: Observation, ctx: ControllerContext) -> np.ndarray:
        return np.array([math.nan, 0.0]) if obs.t_s >= 0.0495 else ctx.robot.gravity_torque(obs.q)

    with pytest.raises(SimulationError, match=r"non-finite") as info:
        simulate(paper_scenario, scripted(paper_scenario, torque), duration_s=0.1)
    assert info.value.time_s == pytest.approx(0.05)
    assert str(info.value).startswith("t = 0.0500 s: ")


def test_infinite_torque_raises_simulation_error(paper_scenario: Scenario) -> None:
    with pytest.raises(SimulationError, match=r"non-finite"):
        simulate(
            paper_scenario, scripted(paper_scenario, constant([math.inf, 0.0])), duration_s=0.05
        )


def test_divergence_raises_simulation_error(write_scenario) -> None:
    # Limits so wide that the state leaves the safe set only when it is no longer finite.
    wide = {
        "robot.torque_limit_Nm": 1.0e300,
        "robot.velocity_limit_rad_s": 1.0e300,
        "robot.position_lower_rad": -1.0e300,
        "robot.position_upper_rad": 1.0e300,
    }
    path = write_scenario(wide)
    scenario = load_scenario(path)
    with pytest.raises(SimulationError, match=r"diverged") as info:
        simulate(scenario, scripted(scenario, constant([1.0e300, -1.0e300])), duration_s=0.1)
    assert info.value.time_s is not None
    assert 0.0 <= info.value.time_s < 0.1
    assert isinstance(info.value, VampcError)


@pytest.mark.parametrize("duration_s", [0.0, -1.0, math.nan, math.inf])
def test_bad_duration(paper_scenario: Scenario, duration_s: float) -> None:
    with pytest.raises(ConfigError, match=r"duration \(--duration\) must be a finite number > 0"):
        simulate(paper_scenario, "ibvs", duration_s=duration_s)


# --------------------------------------------------------------------------------------------------
# build_controller
# --------------------------------------------------------------------------------------------------


def test_build_controller_default_and_by_name(paper_scenario: Scenario) -> None:
    ctrl = build_controller(paper_scenario)
    assert ctrl.name == "proposed"
    assert ctrl.rate_Hz == 1000.0
    assert ctrl.params.force_tolerance_N == 0.5  # from the scenario's controller.params
    default = build_controller(paper_scenario, "ibvs")
    tuned = build_controller(paper_scenario, "ibvs", {"kp_per_s2": 4.0})
    assert tuned.params.kp_per_s2 == 4.0
    assert tuned.params.kv_per_s == default.params.kv_per_s


def test_build_controller_unknown_name(paper_scenario: Scenario) -> None:
    with pytest.raises(ControllerError, match=r"unknown controller 'nope'.*ibvs"):
        build_controller(paper_scenario, "nope")


def test_build_controller_unknown_parameter_names_file_and_key(paper_scenario: Scenario) -> None:
    with pytest.raises(ConfigError, match=r"unknown parameter\(s\) bogus; known: .*kp_per_s2") as e:
        build_controller(paper_scenario, "ibvs", {"bogus": 1.0})
    assert e.value.file == paper_scenario.path
    assert e.value.key == "controller.params.ibvs.bogus"


def test_build_controller_bad_parameter_value_names_the_dotted_key(
    paper_scenario: Scenario,
) -> None:
    with pytest.raises(ConfigError, match=r"must be >= 0") as e:
        build_controller(paper_scenario, "ibvs", {"kp_per_s2": -1.0})
    assert e.value.key == "controller.params.ibvs.kp_per_s2"


def test_log_follows_the_pinocchio_plant(ibvs_log: Log, paper_scenario: Scenario) -> None:
    """The loop's plant step is PinocchioPlant.step under the logged (saturated) torque."""
    plant = PinocchioPlant(paper_scenario.build_robot(), paper_scenario.environment)
    state = plant.reset(ibvs_log.q[0], ibvs_log.dq[0])
    for i in range(50):
        np.testing.assert_array_equal(state.q, ibvs_log.q[i])
        np.testing.assert_array_equal(state.dq, ibvs_log.dq[i])
        np.testing.assert_array_equal(state.tool_position_world_m, ibvs_log.position_world[i])
        np.testing.assert_array_equal(state.contact_force_world_N, ibvs_log.force_world_N[i])
        state = plant.step(ibvs_log.tau_Nm[i], 1e-3)


# --------------------------------------------------------------------------------------------------
# A run that stops early keeps the log of the rows done
# --------------------------------------------------------------------------------------------------


def fail_at(t_fail_s: float, error: BaseException) -> Callable[..., np.ndarray]:
    """Gravity compensation that raises ``error`` from ``t_fail_s`` on."""

    def torque(obs: Observation, ctx: ControllerContext) -> np.ndarray:
        if obs.t_s >= t_fail_s - 1e-9:
            raise error
        return ctx.robot.gravity_torque(obs.q)

    return torque


@pytest.mark.parametrize(
    ("error", "internal"),
    [(ControllerError("the controller gave up"), False), (RuntimeError("a bug"), True)],
    ids=["vampc-error", "internal-error"],
)
def test_a_failed_run_carries_the_log_of_the_rows_done(
    paper_scenario: Scenario, error: BaseException, internal: bool
) -> None:
    full = simulate(paper_scenario, scripted(paper_scenario, gravity_compensation), duration_s=0.1)
    with pytest.raises(SimulationFailed) as info:
        simulate(paper_scenario, scripted(paper_scenario, fail_at(0.05, error)), duration_s=0.1)
    failed = info.value
    assert isinstance(failed, SimulationError)
    assert failed.__cause__ is error
    assert failed.internal is internal
    assert failed.time_s == pytest.approx(0.05)
    assert str(failed).startswith("t = 0.0500 s: ")
    log = failed.log
    assert (log.status, log.stopped_at_s) == ("failed", failed.time_s)
    assert log.reason == ("RuntimeError: a bug" if internal else "the controller gave up")
    assert log.n_steps == 50  # the rows before the step that failed
    assert_logs_bit_identical(log, dataclasses.replace(full.head(50), **_stop_fields(log)))


def _stop_fields(log: Log) -> dict[str, Any]:
    return {"status": log.status, "reason": log.reason, "stopped_at_s": log.stopped_at_s}


def test_a_state_that_becomes_non_finite_keeps_the_rows_up_to_it(write_scenario) -> None:
    scenario = load_scenario(
        write_scenario(
            {
                "robot.torque_limit_Nm": 1.0e300,
                "robot.velocity_limit_rad_s": 1.0e300,  # past the safe set of the controlled stop
                "robot.position_lower_rad": -1.0e300,
                "robot.position_upper_rad": 1.0e300,
            }
        )
    )
    with pytest.raises(SimulationFailed, match="diverged") as info:
        simulate(scenario, scripted(scenario, constant([1.0e300, -1.0e300])), duration_s=0.1)
    log = info.value.log
    assert log.n_steps >= 1
    # the last row is the step whose plant step diverged: its state is still finite
    assert log.t_s[-1] == pytest.approx(info.value.time_s)
    assert np.all(np.isfinite(log.q)) and np.all(np.isfinite(log.dq))


def test_an_interrupted_run_carries_the_log_so_far(paper_scenario: Scenario) -> None:
    ctrl = scripted(paper_scenario, fail_at(0.02, KeyboardInterrupt()))
    with pytest.raises(SimulationInterrupted) as info:
        simulate(paper_scenario, ctrl, duration_s=0.1)
    assert isinstance(info.value, KeyboardInterrupt)
    log = info.value.log
    assert (log.status, log.reason, log.n_steps) == ("interrupted", "interrupted", 20)
    assert log.stopped_at_s == pytest.approx(0.02) == info.value.time_s
    assert log.true_features_px.shape == (20, 2) and np.all(np.isfinite(log.true_features_px))


def test_a_failure_at_the_first_step_gives_an_empty_log(paper_scenario: Scenario) -> None:
    ctrl = scripted(paper_scenario, fail_at(0.0, ControllerError("infeasible at once")))
    with pytest.raises(SimulationFailed) as info:
        simulate(paper_scenario, ctrl, duration_s=0.1)
    assert info.value.log.n_steps == 0
    assert info.value.time_s == 0.0


def test_bad_input_before_the_first_step_is_not_a_failed_run(paper_scenario: Scenario) -> None:
    with pytest.raises(ConfigError) as info:
        simulate(paper_scenario, "ibvs", duration_s=-1.0)
    assert not isinstance(info.value, SimulationFailed)


def test_a_completed_run_says_so(ibvs_log: Log) -> None:
    assert (ibvs_log.status, ibvs_log.reason, ibvs_log.stopped_at_s) == ("completed", None, None)
