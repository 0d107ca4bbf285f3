"""The multi-rate simulator (Section 5.2): plant and joint/force sensors at 1 kHz, camera 50 Hz.

Per plant step ``i`` (time ``t = i dt``):

1. sensors: joints (exact), force sensor at its rate (held), camera at its frame rate (held
   between frames, seeded pixel noise);
2. the controller is called at its own rate with an :class:`Observation` and returns a torque
   command (held between calls);
3. actuator saturation at the torque limits (``tau = clip(tau_cmd, -tau_max, tau_max)``);
4. forward dynamics with the contact force, Eq. 1: ``M ddq + C dq + G + J^T F_e = tau``
   (Pinocchio's ABA), and a semi-implicit Euler step ``dq += dt ddq; q += dt dq``;
5. a log row: the state at ``t``, the torques applied over ``[t, t + dt)`` and the contact
   force at ``t``.

The loop reads only the plant's own robot model; the controller sees only observations. The same
scenario and seed give the same log, bit for bit.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from vampc.controllers.base import (
    Controller,
    ControllerContext,
    Observation,
    make_controller,
)
from vampc.errors import ConfigError, ControllerError, SimulationError

if TYPE_CHECKING:
    from vampc.scenario.load import Scenario

from vampc.sim.log import Log

__all__ = ["Log", "build_controller", "controller_context", "simulate"]

FloatArray = NDArray[np.float64]


def controller_context(scenario: Scenario) -> ControllerContext:
    """The controller's models, limits and references for a scenario."""
    robot = scenario.robot
    limits = robot.limits
    return ControllerContext(
        robot=robot,
        features=scenario.point_features,
        environment=scenario.environment,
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
        The log.

    Raises:
        SimulationError: If the state becomes non-finite.
    """
    if controller is None or isinstance(controller, str):
        controller = build_controller(scenario, controller)
    controller.reset()
    sim = scenario.config.simulation
    duration = sim.duration_s if duration_s is None else float(duration_s)
    if not (math.isfinite(duration) and duration > 0):
        raise ConfigError(f"duration must be > 0, got {duration}", key="simulation.duration_s")
    dt = 1.0 / sim.plant_rate_Hz
    n_steps = round(duration * sim.plant_rate_Hz) + 1

    plant = scenario.build_robot()
    model, data = plant.model, plant.data
    ee = plant.ee_frame_id
    n = plant.n
    camera = scenario.build_camera()
    from vampc.model.camera import PointFeatures

    plant_features = PointFeatures(
        camera,
        plant,
        scenario.point_features.points,
        scenario.point_features.frame,
    )
    sensor = scenario.build_force_sensor()
    env = scenario.environment
    path = scenario.path_reference
    force_cmd = scenario.force_command
    direction = np.asarray(force_cmd.direction_world, dtype=float)
    tau_max = np.asarray(plant.limits.torque_limit_Nm, dtype=float)
    m = plant_features.dim

    camera_period = 1.0 / camera.frame_rate_Hz
    rate = float(controller.rate_Hz)
    if not (math.isfinite(rate) and 0.0 < rate <= sim.plant_rate_Hz):
        raise ControllerError(
            f"controller '{controller.name}' has rate_Hz = {controller.rate_Hz}; it must be > 0 "
            f"and at most the plant rate ({sim.plant_rate_Hz} Hz)"
        )
    ctrl_period_steps = round(sim.plant_rate_Hz / rate)
    if abs(ctrl_period_steps * rate - sim.plant_rate_Hz) > 1e-6 * sim.plant_rate_Hz:
        raise ControllerError(
            f"controller '{controller.name}' has rate_Hz = {rate}, which does not divide the "
            f"plant rate ({sim.plant_rate_Hz} Hz)"
        )

    log = Log(
        scenario=scenario.name,
        controller=controller.name,
        t_s=cast(FloatArray, np.arange(n_steps) * dt),  # int array * float -> float64
        q=np.empty((n_steps, n)),
        dq=np.empty((n_steps, n)),
        tau_Nm=np.empty((n_steps, n)),
        tau_cmd_Nm=np.empty((n_steps, n)),
        force_world_N=np.empty((n_steps, 3)),
        force_measured_N=np.empty((n_steps, 3)),
        force_command_N=np.empty(n_steps),
        force_direction_world=direction,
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

    q = scenario.initial_q.copy()
    dq = scenario.initial_dq.copy()
    tau_cmd = np.zeros(n)
    s_ref: FloatArray | None = None
    s_meas = np.zeros(m)
    camera_time = -math.inf
    next_frame_index = 0
    lwa = pin.LOCAL_WORLD_ALIGNED
    zero3 = np.zeros(3)
    rotation_ee = np.empty((n_steps, 3, 3))

    # References depend on time only: evaluated for the whole run before the loop.
    for i, t in enumerate(log.t_s):
        log.desired_position_world[i] = path.position(t)
        log.force_command_N[i] = force_cmd.magnitude_N(t)
        log.phase[i] = path.phase_name(t)
    log.desired_features_px[:] = _desired_features(scenario, log)
    desired_features = log.desired_features_px
    desired_position = log.desired_position_world
    force_command = log.force_command_N.tolist()
    phases = log.phase

    bar = _progress_bar(duration, progress)
    wall0 = time.perf_counter()
    for i in range(n_steps):
        t = i * dt
        # -- plant kinematics and contact (true values) --
        pin.forwardKinematics(model, data, q, dq)
        placement = pin.updateFramePlacement(model, data, ee)
        p_ee = placement.translation.copy()
        rotation_ee[i] = placement.rotation
        v_ee = pin.getFrameVelocity(model, data, ee, lwa).linear
        f_true = env.force_on_environment(p_ee, v_ee) if not env.is_empty else zero3
        # -- sensors --
        new_frame = False
        if t + 1e-9 >= next_frame_index * camera_period:
            s_true = plant_features.features(q)
            s_meas = camera.noisy(s_true) if camera.pixel_noise_std_px > 0 else s_true
            camera_time = t
            next_frame_index += 1
            new_frame = True
        f_meas = sensor.sample(t, f_true)
        s_d = desired_features[i]
        # -- controller at its rate --
        if i % ctrl_period_steps == 0:
            obs = Observation(
                t_s=t,
                q=q.copy(),
                dq=dq.copy(),
                features_px=s_meas,
                camera_time_s=camera_time,
                new_camera_frame=new_frame,
                force_world_N=np.array(f_meas, dtype=float),
                desired_features_px=s_d,
                desired_position_world=desired_position[i],
                force_command_N=force_command[i],
                force_direction_world=direction,
                phase=phases[i],
            )
            out = controller.step(obs)
            tau_cmd = np.asarray(out.torque_Nm, dtype=float)
            if tau_cmd.shape != (n,) or not math.isfinite(float(tau_cmd.sum())):
                raise SimulationError(
                    f"controller '{controller.name}' returned a non-finite or wrong-shape torque "
                    f"{tau_cmd!r}; expected {n} finite values",
                    time_s=t,
                )
            s_ref = out.reference_features_px
            if out.solve_ms is not None:
                log.solve_ms.append(float(out.solve_ms))
            events = out.info.get("events") if out.info else None
            if events:
                log.events.append({"t_s": t, **events})
        # -- actuator saturation (the only clipping in the loop, and it is logged) --
        tau = np.minimum(np.maximum(tau_cmd, -tau_max), tau_max)
        # -- log row --
        log.q[i] = q
        log.dq[i] = dq
        log.tau_Nm[i] = tau
        log.tau_cmd_Nm[i] = tau_cmd
        log.force_world_N[i] = f_true
        log.force_measured_N[i] = f_meas
        log.position_world[i] = p_ee
        log.features_px[i] = s_meas
        log.reference_features_px[i] = s_d if s_ref is None else s_ref
        if on_step is not None:
            on_step(t, q)
        # -- forward dynamics with the contact force (Eq. 1) and semi-implicit Euler --
        if f_true is zero3:
            ddq = pin.aba(model, data, q, dq, tau)
        else:
            jac = pin.computeFrameJacobian(model, data, q, ee, lwa)[:3]
            ddq = pin.aba(model, data, q, dq, tau - jac.T @ f_true)
        dq = dq + dt * ddq
        q = q + dt * dq
        if not math.isfinite(float(q.sum()) + float(dq.sum())):  # NaN or inf anywhere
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
    log.true_features_px[:] = _true_features(plant_features, plant, log, rotation_ee)
    return log


def _desired_features(scenario: Scenario, log: Log) -> FloatArray:
    """s_d at every logged time, px, (N, 2k) (the desired path seen by the camera)."""
    return np.array([scenario.desired_features(t) for t in log.t_s])


def _true_features(features: Any, robot: Any, log: Log, rotation_ee: FloatArray) -> FloatArray:
    """Noise-free features of every logged state, px, (N, 2k).

    Vectorised over the log for the common case (fixed camera, points on the end effector);
    any other case evaluates the feature model state by state.
    """
    camera = features.camera
    on_ee = not features.in_world and robot.frame_id(features.frame) == robot.ee_frame_id
    if camera.is_eye_in_hand or not on_ee:
        return np.array([features.features(q) for q in log.q])
    t_wc = camera.transform_camera_to_world()
    r_wc, t_c = t_wc[:3, :3], t_wc[:3, 3]
    p_w = log.position_world[:, None, :] + np.einsum("nij,kj->nki", rotation_ee, features.points)
    p_c = (p_w - t_c) @ r_wc  # (N, k, 3)
    intr = camera.intrinsics
    z = p_c[..., 2]
    out = np.empty((log.n_steps, 2 * features.n_points))
    out[:, 0::2] = intr.fx_px * p_c[..., 0] / z + intr.cx_px
    out[:, 1::2] = intr.fy_px * p_c[..., 1] / z + intr.cy_px
    return out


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
