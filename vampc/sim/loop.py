"""The multi-rate simulator (Section 5.2): plant and joint/force sensors at 1 kHz, camera 50 Hz.

Per plant step ``i`` (time ``t = i dt``), :func:`simulate` runs these named steps:

1. sensors (:mod:`vampc.sim.sensors`): joints (exact), force sensor at its rate (held), camera at
   its frame rate (held between frames, seeded pixel noise), with the scenario's faults
   (:mod:`vampc.sim.faults`: frame drops and latency, feature loss, force-sensor dropouts; each
   dropped frame and each loss of a feature or of the force sensor is a ``kind: "fault"`` event);
2. observation and controller: at its own rate the controller turns an :class:`Observation` into
   a torque command (held between calls), through the
   :class:`~vampc.controllers.safety.SafetySupervisor` (outside the safe set of ``safety:`` it
   replaces the controller with the controlled stop, a ``kind: "controlled_stop"`` event);
3. actuator saturation at the torque limits (``tau = clip(tau_cmd, -tau_max, tau_max)``);
4. a log row: the state at ``t``, the torques applied over ``[t, t + dt)`` and the contact
   force at ``t``;
5. the plant step (:class:`vampc.sim.plant.PinocchioPlant`): forward dynamics with the contact
   force, Eq. 1: ``M ddq + C dq + G + J^T F_e = tau`` (``RobotModel.forward_dynamics``, Pinocchio's
   ABA), and a semi-implicit Euler step ``dq += dt ddq; q += dt dq``; with
   ``simulation.engine: mujoco`` the step of :class:`vampc.sim.mujoco_plant.MujocoPlant`
   (MuJoCo's contact solver and friction, the same integration scheme).

The plant has its own robot model (of ``robot:``, the truth; the camera sensor projects with the
true camera, the plant's contact uses the true planes); the controller sees only observations and
has its own models (:func:`controller_context`; they differ from the truth with the scenario's
``controller_model:`` section). The same scenario and
seed give the same log, bit for bit.

A run that fails after its first step began (a non-finite state, a controller or solver error)
raises :class:`~vampc.sim.log.SimulationFailed` and an interrupted one (``KeyboardInterrupt``)
:class:`~vampc.sim.log.SimulationInterrupted`; both carry the log of the rows done (``.log``,
``.time_s``), so that nothing that ran is lost. Bad input found before the first step
(a bad duration, a controller rate that does not divide the plant rate) raises as itself.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import NDArray

from vampc.controllers.base import (
    Controller,
    ControllerContext,
    Observation,
    make_controller,
)
from vampc.controllers.safety import SafetyLimits, SafetySupervisor
from vampc.errors import ConfigError, ControllerError, SimulationError, VampcError
from vampc.model.features import FrameStates, PointFeatures
from vampc.sim.faults import camera_faults_from_config, force_sensor_faults_from_config
from vampc.sim.log import Log, SimulationFailed, SimulationInterrupted
from vampc.sim.plant import PinocchioPlant, Plant, PlantState
from vampc.sim.sensors import CameraSensor, ForceSensor

if TYPE_CHECKING:
    from vampc.model.robot import RobotModel
    from vampc.scenario.load import Scenario

__all__ = [
    "Log",
    "SimulationFailed",
    "SimulationInterrupted",
    "build_controller",
    "controller_context",
    "simulate",
]

FloatArray = NDArray[np.float64]


def controller_context(scenario: Scenario) -> ControllerContext:
    """The controller's models, limits and references for a scenario.

    The models are the controller's (``Scenario.controller_robot``, ``controller_features``,
    ``controller_environment``: the truth's own objects unless ``controller_model:`` sets a
    mismatch); the limits, the references and s_d (the desired path seen by the true camera)
    are the truth's.
    """
    robot = scenario.controller_robot
    limits = robot.limits
    return ControllerContext(
        robot=robot,
        features=scenario.controller_features,
        environment=scenario.controller_environment,
        path=scenario.path_reference,
        force_command=scenario.force_command,
        torque_limit_Nm=np.asarray(limits.torque_limit_Nm, dtype=float),
        acceleration_limit_rad_s2=scenario.acceleration_limit_rad_s2,
        position_lower_rad=np.asarray(limits.position_lower_rad, dtype=float),
        position_upper_rad=np.asarray(limits.position_upper_rad, dtype=float),
        velocity_limit_rad_s=np.asarray(limits.velocity_limit_rad_s, dtype=float),
        image_lower_px=scenario.image_lower_px,
        image_upper_px=scenario.image_upper_px,
        plant_rate_Hz=scenario.config.simulation.plant_rate_Hz,
        camera_rate_Hz=scenario.config.camera.frame_rate_Hz,
        desired_features_at=scenario.desired_features,
        desired_features_at_times=scenario.desired_features_at_times,
    )


def build_controller(
    scenario: Scenario, name: str | None = None, params: dict[str, Any] | None = None
) -> Controller:
    """Build the scenario's controller (or ``name``) with the scenario's parameters for it.

    Args:
        scenario: The scenario.
        name: Controller name; default the scenario's ``controller.name``.
        params: Parameter overrides merged over the scenario's parameters for this controller.
    """
    from_scenario = name is None
    name = name or scenario.config.controller.name
    _check_scenario_params(scenario)
    merged = {**scenario.controller_params(name), **(params or {})}
    try:
        return make_controller(name, controller_context(scenario), merged)
    except ControllerError as e:
        if from_scenario and scenario.path is not None:
            raise ConfigError(str(e), file=scenario.path, key="controller.name") from e
        raise
    except ConfigError as e:
        if e.file is None and scenario.path is not None:
            key = (
                e.key.replace("controller.params", f"controller.params.{name}", 1)
                if e.key
                else None
            )
            raise ConfigError(e.reason, file=scenario.path, key=key) from e
        raise


def _check_scenario_params(scenario: Scenario) -> None:
    """Refuse parameters given for unknown controllers, or unknown/bad parameters of any
    controller in the scenario, even those of controllers that are not run (nothing is ignored).
    """
    from vampc.controllers.base import CONTROLLERS, controller_names, parse_params

    names = controller_names()
    for other, values in scenario.config.controller.params.items():
        key = f"controller.params.{other}"
        if other not in CONTROLLERS:
            raise ConfigError(
                f"unknown controller '{other}'; choose one of: {', '.join(names)}",
                file=scenario.path,
                key=key,
            )
        try:
            parse_params(CONTROLLERS[other].Params, values, where=key)
        except ConfigError as e:
            raise ConfigError(e.reason, file=scenario.path, key=e.key) from e


def simulate(
    scenario: Scenario,
    controller: Controller | str | None = None,
    *,
    duration_s: float | None = None,
    progress: bool = False,
    on_step: Callable[[float, FloatArray], None] | None = None,
) -> Log:
    """Run the closed loop.

    Args:
        scenario: The scenario.
        controller: A controller, a controller name, or None for the scenario's controller.
        duration_s: Simulated duration, s; default ``simulation.duration_s``.
        progress: Show a progress bar (simulated time and real-time factor) on stderr when it is
            a terminal.
        on_step: Called as ``on_step(t_s, q)`` after each plant step's log row (e.g. a live
            viewer); it must not modify ``q``.

    Returns:
        The log (``status == "completed"``).

    Raises:
        ConfigError: For a bad duration (before the first step).
        ControllerError: For a controller that cannot run on the scenario (before the first
            step).
        SimulationFailed: If the run fails once its first step began (the state becomes
            non-finite, the controller or its solver fails, ...); a
            :class:`~vampc.errors.SimulationError` carrying the log of the rows done, raised
            from the original error.
        SimulationInterrupted: On ``KeyboardInterrupt`` once the first step began; a
            :class:`KeyboardInterrupt` carrying the log of the rows done.
    """
    run = _RunRecord()
    try:
        return _simulate(scenario, controller, duration_s, progress, on_step, run)
    except KeyboardInterrupt as e:
        if run.log is None:  # nothing ran yet
            raise
        raise SimulationInterrupted(run.rows_done(), run.time_s, e) from e
    except Exception as e:
        if run.log is None:  # bad input found before the first step
            raise
        raise SimulationFailed(run.rows_done(), _failure_time_s(e, run), e) from e


@dataclass
class _RunRecord:
    """What a run has done so far, to give the log of the rows done if it stops early.

    Attributes:
        log: The run's log (None until the loop starts).
        rows: Rows of the log filled in.
        dt_s: Plant step, s.
        wall0: ``time.perf_counter()`` at the start of the loop.
        finish: Fills in what the loop computes after its last step (noise-free features) for a
            log cut to its rows.
        bar: The progress bar, if any.
    """

    log: Log | None = None
    rows: int = 0
    dt_s: float = 0.0
    wall0: float = 0.0
    finish: Callable[[Log, int], None] | None = None
    bar: Any = None

    @property
    def time_s(self) -> float:
        """The simulated time of the step in progress (the first row not done), s."""
        return self.rows * self.dt_s

    def rows_done(self) -> Log:
        """The log cut to its rows done, completed as at the end of a run."""
        if self.log is None:
            raise RuntimeError("no run in progress")
        if self.bar is not None:
            self.bar.close()
        log = self.log.head(self.rows)
        log.wall_time_s = time.perf_counter() - self.wall0
        log.phase = log.phase.astype(str)
        log.true_features_px[:] = np.nan
        if self.finish is not None and self.rows > 0:
            try:
                self.finish(log, self.rows)
            except Exception:  # the run already failed; its log stays usable without them
                log.true_features_px[:] = np.nan
        return log


def _failure_time_s(error: Exception, run: _RunRecord) -> float:
    """The simulated time of a failure: the error's own (a SimulationError's) or the step's."""
    time_s = getattr(error, "time_s", None)
    return float(time_s) if isinstance(time_s, float | int) else run.time_s


def _simulate(
    scenario: Scenario,
    controller: Controller | str | None,
    duration_s: float | None,
    progress: bool,
    on_step: Callable[[float, FloatArray], None] | None,
    run: _RunRecord,
) -> Log:
    """The body of :func:`simulate`; records its progress in ``run``."""
    if controller is None or isinstance(controller, str):
        controller = build_controller(scenario, controller)
    supervisor = _supervisor(scenario, controller)
    supervisor.reset()
    sim = scenario.config.simulation
    duration = scenario.checked_duration(duration_s)  # > 0, and the log fits the memory budget
    dt = 1.0 / sim.plant_rate_Hz
    ctrl_period_steps = _controller_period_steps(controller, sim.plant_rate_Hz)

    plant_robot = scenario.build_robot()
    plant = _build_plant(scenario, plant_robot, dt)
    plant_features = PointFeatures(
        scenario.camera, plant_robot, scenario.point_features.points, scenario.point_features.frame
    )
    camera, force_sensor = _build_sensors(scenario, plant_features)
    tau_max = np.asarray(plant_robot.limits.torque_limit_Nm, dtype=float)
    tau_min = -tau_max
    log = _empty_log(scenario, controller.name, duration, tau_max)
    direction = log.force_direction_world
    desired_features, desired_position = log.desired_features_px, log.desired_position_world
    force_command, phases = log.force_command_N.tolist(), log.phase
    rotation_tool = np.empty((log.n_steps, 3, 3))

    state = plant.reset(scenario.initial_q, scenario.initial_dq)
    tau_cmd = np.zeros(plant.n)
    s_ref: FloatArray | None = None
    faulty = camera.faults.active or force_sensor.has_dropouts
    faults = _FaultEvents(camera, force_sensor, log) if faulty else None
    bar = _progress_bar(duration, progress)
    wall0 = time.perf_counter()

    def finish(log: Log, rows: int) -> None:  # noise-free features of the rows done
        log.true_features_px[:] = _true_features(
            plant_features, plant_robot, log, rotation_tool[:rows]
        )

    run.log, run.dt_s, run.wall0, run.finish, run.bar = log, dt, wall0, finish, bar
    for i in range(log.n_steps):
        t = i * dt
        # -- sensors: camera at its frame rate (held), force sensor at its rate (held) --
        new_frame = camera.sample(t, state.q)
        f_meas = force_sensor.sample(t, state.contact_force_world_N)
        if faults is not None:
            faults.record(t)
        # -- observation and controller, at the controller's rate (the command is held) --
        if i % ctrl_period_steps == 0:
            obs = Observation(
                t_s=t,
                q=state.q.copy(),
                dq=state.dq.copy(),
                features_px=camera.features_px,
                camera_time_s=camera.frame_time_s,
                new_camera_frame=new_frame,
                force_world_N=f_meas,  # read-only, a new array per sample
                desired_features_px=desired_features[i],
                desired_position_world=desired_position[i],
                force_command_N=force_command[i],
                force_direction_world=direction,
                phase=phases[i],
                features_valid=None if camera.all_valid else camera.features_valid,
                camera_q=camera.frame_q,
                force_valid=not force_sensor.stale,
                force_time_s=force_sensor.last_sample_time_s,
            )
            tau_cmd, s_ref = _control(supervisor, obs, plant.n, log)
        # -- actuator saturation (the only clipping in the loop, and it is logged), written
        # straight into the log row: tau = min(max(tau_cmd, -tau_max), tau_max) --
        tau = log.tau_Nm[i]
        np.minimum(np.maximum(tau_cmd, tau_min, out=tau), tau_max, out=tau)
        # -- log row: the state at t, the torque applied over [t, t + dt) --
        _log_row(log, i, state, tau_cmd, f_meas, camera.features_px, s_ref)
        rotation_tool[i] = state.tool_rotation_world
        run.rows = i + 1
        if on_step is not None:
            on_step(t, state.q)
        # -- plant step: forward dynamics with the contact force (Eq. 1), semi-implicit Euler --
        state = plant.step(tau, dt)
        # NaN or inf anywhere (a sum of Python floats: cheaper than NumPy on a few joints)
        if not math.isfinite(sum(state.q.tolist()) + sum(state.dq.tolist())):
            raise SimulationError("the state became non-finite (diverged)", time_s=t)
        if bar is not None and i % 100 == 0:
            elapsed = time.perf_counter() - wall0
            bar.update(min(t, duration) - bar.n)
            bar.set_postfix_str(f"{t / elapsed if elapsed > 0 else 0:.1f}x real time")
    log.wall_time_s = time.perf_counter() - wall0
    if bar is not None:
        bar.update(duration - bar.n)
        bar.close()
    log.phase = log.phase.astype(str)
    # Noise-free features for the metrics, after the loop (the controller never sees them).
    finish(log, log.n_steps)
    return log


def _build_plant(scenario: Scenario, plant_robot: RobotModel, dt_s: float) -> Plant:
    """The plant of ``simulation.engine``: Pinocchio (default) or MuJoCo (imported here only)."""
    if scenario.config.simulation.engine == "mujoco":
        try:
            from vampc.sim.mujoco_plant import MujocoPlant
        except ImportError as e:
            raise ConfigError(
                f"engine 'mujoco' needs the mujoco package ({e}); install it with "
                "`pip install 'vampc[mujoco]'`",
                file=scenario.path,
                key="simulation.engine",
            ) from e
        friction = [plane.friction for plane in scenario.config.environment.planes]
        return MujocoPlant(plant_robot, scenario.environment, friction=friction, timestep_s=dt_s)
    return PinocchioPlant(plant_robot, scenario.environment)


def _controller_period_steps(controller: Controller, plant_rate_Hz: float) -> int:
    """Plant steps per controller call; the controller rate must divide the plant rate."""
    rate = float(controller.rate_Hz)
    if not (math.isfinite(rate) and 0.0 < rate <= plant_rate_Hz):
        raise ControllerError(
            f"controller '{controller.name}' has rate_Hz = {controller.rate_Hz}; it must be > 0 "
            f"and at most the plant rate ({plant_rate_Hz} Hz)"
        )
    steps = round(plant_rate_Hz / rate)
    if abs(steps * rate - plant_rate_Hz) > 1e-6 * plant_rate_Hz:
        raise ControllerError(
            f"controller '{controller.name}' has rate_Hz = {rate}, which does not divide the "
            f"plant rate ({plant_rate_Hz} Hz)"
        )
    return int(steps)


def _supervisor(scenario: Scenario, controller: Controller) -> SafetySupervisor:
    """The controller inside the safety supervisor of the scenario's ``safety:`` section."""
    cfg = scenario.config.safety
    try:
        limits = SafetyLimits.from_context(
            controller.context,
            force_limit_N=cfg.force_limit_N,
            force_stale_limit_s=cfg.force_stale_limit_s,
            brake_rate_per_s=cfg.brake_rate_per_s,
        )
    except ConfigError as e:
        raise ConfigError(e.reason, file=scenario.path, key=e.key) from e
    return SafetySupervisor(controller, limits)


class _FaultEvents:
    """Records the sensors' faults as ``kind: "fault"`` events of the log: each dropped frame,
    each loss and recovery of a feature point, each start and end of a force-sensor dropout."""

    def __init__(self, camera: CameraSensor, force_sensor: ForceSensor, log: Log) -> None:
        self.camera, self.force_sensor, self.log = camera, force_sensor, log
        self._dropped = 0
        self._valid = camera.features_valid
        self._stale = False

    def record(self, t_s: float) -> None:
        """Compare the sensors with the previous step and log what changed at ``t_s``."""
        events = self.log.events
        camera = self.camera
        if camera.frames_dropped != self._dropped:
            self._dropped = camera.frames_dropped
            events.append({"t_s": t_s, "kind": "fault", "fault": "camera_frame_dropped"})
        valid = camera.features_valid
        if valid is not self._valid:
            for j in np.flatnonzero(valid != self._valid).tolist():
                fault = "feature_regained" if valid[j] else "feature_lost"
                events.append({"t_s": t_s, "kind": "fault", "fault": fault, "point": j})
            self._valid = valid
        stale = self.force_sensor.stale
        if stale != self._stale:
            fault = "force_sensor_dropout" if stale else "force_sensor_recovered"
            events.append({"t_s": t_s, "kind": "fault", "fault": fault})
            self._stale = stale


def _build_sensors(
    scenario: Scenario, plant_features: PointFeatures
) -> tuple[CameraSensor, ForceSensor]:
    """The camera and force sensors of a run, seeded from ``simulation.seed`` (camera noise: the
    seed, force sensor: the seed + 1, camera frame drops: the seed + 2, so that the sequences are
    independent), with the scenario's faults."""
    seed = scenario.config.simulation.seed
    faults = scenario.config.faults
    try:
        camera = CameraSensor(
            plant_features,
            pixel_noise_std_px=scenario.config.camera.pixel_noise_std_px,
            seed=seed,
            faults=camera_faults_from_config(faults),
            drop_seed=seed + 2,
        )
    except VampcError as e:
        raise ConfigError(str(e), file=scenario.path, key="camera.pixel_noise_std_px") from e
    cfg = scenario.config.force_sensor
    try:
        force_sensor = ForceSensor(
            cfg.rate_Hz,
            cfg.noise_std_N,
            cfg.bias_N,
            seed=seed + 1,
            faults=force_sensor_faults_from_config(faults),
        )
    except VampcError as e:
        raise ConfigError(str(e), file=scenario.path, key="force_sensor") from e
    return camera, force_sensor


def _empty_log(scenario: Scenario, controller: str, duration_s: float, tau_max: FloatArray) -> Log:
    """A log of the run's length whose references (time functions only) are filled in."""
    sim = scenario.config.simulation
    n_steps = round(duration_s * sim.plant_rate_Hz) + 1
    dt = 1.0 / sim.plant_rate_Hz
    n = scenario.robot.n
    m = scenario.point_features.dim
    log = Log(
        scenario=scenario.name,
        controller=controller,
        t_s=cast(FloatArray, np.arange(n_steps) * dt),  # int array * float -> float64
        q=np.empty((n_steps, n)),
        dq=np.empty((n_steps, n)),
        tau_Nm=np.empty((n_steps, n)),
        tau_cmd_Nm=np.empty((n_steps, n)),
        force_world_N=np.empty((n_steps, 3)),
        force_measured_N=np.empty((n_steps, 3)),
        force_command_N=np.empty(n_steps),
        force_direction_world=np.asarray(scenario.force_command.direction_world, dtype=float),
        position_world=np.empty((n_steps, 3)),
        desired_position_world=np.empty((n_steps, 3)),
        features_px=np.empty((n_steps, m)),
        desired_features_px=np.empty((n_steps, m)),
        reference_features_px=np.empty((n_steps, m)),
        true_features_px=np.empty((n_steps, m)),
        phase=np.empty(n_steps, dtype=object),
        torque_limit_Nm=tau_max,
        image_lower_px=scenario.image_lower_px,
        image_upper_px=scenario.image_upper_px,
    )
    path, force_cmd = scenario.path_reference, scenario.force_command
    for i, t in enumerate(log.t_s):
        log.desired_position_world[i] = path.position(t)
        log.force_command_N[i] = force_cmd.magnitude_N(t)
        log.phase[i] = path.phase_name(t)
    log.desired_features_px[:] = _desired_features(scenario, log)
    return log


def _control(
    controller: SafetySupervisor, obs: Observation, n: int, log: Log
) -> tuple[FloatArray, FloatArray | None]:
    """One (supervised) controller call: the torque command (checked) and the reference features
    s_r.

    Appends the solve time and the controller's events to the log.

    Raises:
        SimulationError: If the command is not n finite values.
    """
    out = controller.step(obs)
    tau_cmd = np.asarray(out.torque_Nm, dtype=float)
    if tau_cmd.shape != (n,) or not math.isfinite(sum(tau_cmd.tolist())):
        raise SimulationError(
            f"controller '{controller.name}' returned a non-finite or wrong-shape torque "
            f"{tau_cmd!r}; expected {n} finite values",
            time_s=obs.t_s,
        )
    if out.solve_ms is not None:
        log.solve_ms.append(float(out.solve_ms))
    events = out.info.get("events") if out.info else None
    if events:
        log.events.append({"t_s": obs.t_s, **events})
    return tau_cmd, out.reference_features_px


def _log_row(
    log: Log,
    i: int,
    state: PlantState,
    tau_cmd: FloatArray,
    f_meas: FloatArray,
    s_meas: FloatArray,
    s_ref: FloatArray | None,
) -> None:
    """Row i of the log: the state at t_i and what was measured and commanded there (the
    applied torque ``log.tau_Nm[i]`` is written by the saturation step)."""
    log.q[i] = state.q
    log.dq[i] = state.dq
    log.tau_cmd_Nm[i] = tau_cmd
    log.force_world_N[i] = state.contact_force_world_N
    log.force_measured_N[i] = f_meas
    log.position_world[i] = state.tool_position_world_m
    log.features_px[i] = s_meas
    log.reference_features_px[i] = log.desired_features_px[i] if s_ref is None else s_ref


def _desired_features(scenario: Scenario, log: Log) -> FloatArray:
    """s_d at every logged time, px, (N, 2k) (the desired path seen by the camera)."""
    return scenario.desired_features_at_times(log.t_s.tolist())


def _true_features(
    features: PointFeatures, robot: RobotModel, log: Log, rotation_tool: FloatArray
) -> FloatArray:
    """Noise-free features of every logged state, px, (N, 2k).

    One batched evaluation of the feature model from the logged tool poses when the points and
    the camera ride on the tool frame or are fixed (the shipped scenarios); any other frame is
    evaluated state by state.
    """
    ee = robot.ee_frame_id
    moving = {features.points_frame_id, features.mount_frame_id} - {None}
    if not moving <= {ee}:
        return np.array([features.features(q) for q in log.q])
    tool = FrameStates(rotation_tool, log.position_world)
    points_frame = None if features.points_frame_id is None else tool
    mount_frame = None if features.mount_frame_id is None else tool
    values = features.evaluate(points_frame, mount_frame, jacobian=False)
    return np.broadcast_to(values.pixels_px, log.features_px.shape)


def _progress_bar(duration_s: float, enabled: bool) -> Any:
    if not enabled or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    return tqdm(
        total=duration_s,
        unit="s",
        unit_scale=False,
        bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} s simulated [{elapsed}<{remaining}{postfix}]",
        file=sys.stderr,
        leave=False,
    )
