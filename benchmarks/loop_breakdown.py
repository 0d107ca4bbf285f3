"""Per-plant-step cost of the 1 kHz loop, part by part (docs/performance.md "The 1 kHz loop").

Usage::

    PYTHONPATH=. python benchmarks/loop_breakdown.py [SCENARIO] [CONTROLLER] [--repeats R]

The closed loop is run ``R`` times and its best wall time kept, with the MPC steps (their
``MPCStep.wall_time_ms``, through the controller's ``on_step`` hook) counted apart: what remains
is the work done at every plant step. One more run records what each part of the loop saw (the
controller's observations and outputs through a delegating controller, the states and torques
from the log); then each part is run again on its recorded sequence, ``R`` times from a fresh
state (reset plant, sensors, admittance, force estimator and reference, observer), and the best
time is kept (the least noisy measurement on a shared machine). The MPC's parts are replayed
through their public (checked) methods on the inputs the controller gave them (the tool
position, the force estimate and the contact feed-forward recomputed from the observations);
the controller's own calls are replayed whole on the recorded observations (the same MPC
solves, counted apart).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from vampc.controllers.admittance import VisualAdmittance
from vampc.controllers.base import Controller, ControlOutput, Observation
from vampc.controllers.disturbance_observer import DisturbanceObserver
from vampc.controllers.force_estimation import ForceEstimator
from vampc.controllers.force_reference import ForceReference
from vampc.controllers.mpc.controller import MPCController, MPCStep, contact_feedforward_N
from vampc.controllers.safety import SafetyLimits, safe_set_violation
from vampc.controllers.torque_generator import TorqueGenerator
from vampc.model.features import PointFeatures
from vampc.scenario.load import Scenario, load_scenario
from vampc.sim.log import Log
from vampc.sim.loop import build_controller, simulate
from vampc.sim.plant import PinocchioPlant
from vampc.sim.sensors import CameraSensor, ForceSensor


class _Recording(Controller):
    """Runs a controller and keeps every observation and output (and the time of each call)."""

    name = "recording"
    Params = dict

    def __init__(self, inner: Controller) -> None:
        super().__init__(inner.context, {})
        self.inner = inner
        self.rate_Hz = inner.rate_Hz
        self.calls: list[tuple[Observation, ControlOutput]] = []
        self.step_s = 0.0

    def reset(self) -> None:
        self.inner.reset()
        self.calls = []
        self.step_s = 0.0

    def step(self, obs: Observation) -> ControlOutput:
        start = time.perf_counter()
        out = self.inner.step(obs)
        self.step_s += time.perf_counter() - start
        self.calls.append((obs, out))
        return out


def _best_s(run: Callable[[], Any], prepare: Callable[[], Any] | None, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        if prepare is not None:
            prepare()
        start = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - start)
    return float(best)


def _parts(scenario: Scenario, log: Log, recording: _Recording, repeats: int) -> dict[str, float]:
    """Best time of each part on its recorded sequence, s (whole run)."""
    calls = recording.calls
    context = recording.context
    parts: dict[str, float] = {}
    robot = scenario.build_robot()
    plant = PinocchioPlant(robot, scenario.environment)
    q0, dq0 = log.q[0].copy(), log.dq[0].copy()
    taus = [row.copy() for row in log.tau_Nm[:-1]]
    dt = float(log.t_s[1] - log.t_s[0])

    def plant_run() -> None:
        for tau in taus:
            plant.step(tau, dt)

    parts["plant step (Eq. 1, Euler, kinematics, contact)"] = _best_s(
        plant_run, lambda: plant.reset(q0, dq0), repeats
    )
    cfg = scenario.config
    force_sensor = ForceSensor(cfg.force_sensor.rate_Hz, cfg.force_sensor.noise_std_N)
    forces = [(float(t), f.copy()) for t, f in zip(log.t_s, log.force_world_N, strict=True)]
    parts["force sensor"] = _best_s(
        lambda: [force_sensor.sample(t, f) for t, f in forces], force_sensor.reset, repeats
    )
    features = scenario.point_features
    plant_features = PointFeatures(scenario.camera, robot, features.points, features.frame)
    camera = CameraSensor(plant_features, pixel_noise_std_px=cfg.camera.pixel_noise_std_px)
    joints = [(float(t), q.copy()) for t, q in zip(log.t_s, log.q, strict=True)]
    parts["camera (its 50 Hz frames included)"] = _best_s(
        lambda: [camera.sample(t, q) for t, q in joints], camera.reset, repeats
    )
    fields = [{f.name: getattr(obs, f.name) for f in dataclasses.fields(obs)} for obs, _ in calls]
    parts["observation"] = _best_s(lambda: [Observation(**v) for v in fields], None, repeats)
    limits = SafetyLimits.from_context(context)
    observations = [obs for obs, _ in calls]
    parts["safe-set check"] = _best_s(
        lambda: [safe_set_violation(obs, limits) for obs in observations], None, repeats
    )
    inner = recording.inner
    if isinstance(inner, MPCController):
        parts.update(_mpc_parts(inner, calls, dt, repeats))
    admittance = getattr(recording.inner, "admittance", None)
    if isinstance(admittance, VisualAdmittance):
        parts["visual admittance (its 50 Hz image map included)"] = _best_s(
            lambda: [admittance.update(obs, dt) for obs in observations],
            admittance.reset,
            repeats,
        )
    return parts


def _mpc_parts(
    controller: MPCController,
    calls: list[tuple[Observation, ControlOutput]],
    dt: float,
    repeats: int,
) -> dict[str, float]:
    """Best time of each 1 kHz part of an MPC controller on its recorded inputs, s (whole run)."""
    context, p = controller.context, controller.params
    robot = context.robot
    observations = [obs for obs, _ in calls]
    plans = [out.info["planned_acceleration_rad_s2"] for _, out in calls]
    parts: dict[str, float] = {}
    parts["tool position (controller's model)"] = _best_s(
        lambda: [robot.ee_position(o.q) for o in observations], None, repeats
    )
    forces = [o.force_world_N for o in observations]
    if controller.force_estimator is not None:
        positions = [robot.ee_position(o.q) for o in observations]
        estimator = ForceEstimator(
            context.environment,
            controller.force_estimator.params,
            prior_stiffness_N_per_m=controller.force_estimator.prior_stiffness_N_per_m,
            rate_Hz=context.plant_rate_Hz,
        )
        inputs = [
            (o.force_world_N, o.force_valid, x, o.force_direction_world, dt)
            for o, x in zip(observations, positions, strict=True)
        ]
        parts["force estimator"] = _best_s(
            lambda: [estimator.update(*a) for a in inputs], estimator.reset, repeats
        )
        estimator.reset()
        estimates = [estimator.update(*a) for a in inputs]
        margin = p.contact_feedforward_margin_N
        forces = [
            contact_feedforward_N(e, o.force_direction_world, margin)
            for o, e in zip(observations, estimates, strict=True)
        ]
        if controller.force_reference is not None:
            reference = ForceReference(context, controller.force_reference.params)
            triples = list(zip(observations, estimates, positions, strict=True))
            parts["force reference (its 50 Hz image map included)"] = _best_s(
                lambda: [reference.update(o, dt, e, x) for o, e, x in triples],
                reference.reset,
                repeats,
            )
    generator = TorqueGenerator(robot, context.torque_limit_Nm)
    held = list(zip(observations, plans, forces, strict=True))
    parts["torque generator"] = _best_s(
        lambda: [generator.torque(o.q, o.dq, u, f) for o, u, f in held], None, repeats
    )
    if controller.disturbance_observer is not None:
        observer = DisturbanceObserver(
            robot, controller.disturbance_observer.params, torque_limit_Nm=context.torque_limit_Nm
        )
        commands = [(o, f, generator.torque(o.q, o.dq, u, f)) for o, u, f in held]
        parts["disturbance observer"] = _best_s(
            lambda: [
                observer.compensated_torque(o.t_s, o.q, o.dq, f, c.torque_Nm, c.contact_torque_Nm)
                for o, f, c in commands
            ],
            observer.reset,
            repeats,
        )
    return parts


def _controller_calls_s(
    controller: Controller, observations: list[Observation], solve_s: list[float], repeats: int
) -> float:
    """Best time of the controller's calls replayed on the recorded observations, without its
    MPC steps (``solve_s[0]``, counted by the ``on_step`` hook), s (whole run)."""
    best = np.inf
    for _ in range(repeats):
        controller.reset()
        solve_s[0] = 0.0
        start = time.perf_counter()
        for obs in observations:
            controller.step(obs)
        best = min(best, time.perf_counter() - start - solve_s[0])
    return float(best)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", nargs="?", default="two_link_paper")
    parser.add_argument("controller", nargs="?", default="proposed")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    scenario = load_scenario(args.scenario)
    controller = build_controller(scenario, args.controller)
    solve_s = [0.0]

    def count(step: MPCStep) -> None:  # the MPC steps (stage and solve): not the 1 kHz loop
        solve_s[0] += 1e-3 * step.wall_time_ms

    if isinstance(controller, MPCController):
        controller.on_step = count
    best_wall, best_solve = np.inf, np.inf
    simulate(scenario, controller, duration_s=0.1)  # warm up
    for _ in range(args.repeats):
        solve_s[0] = 0.0
        log = simulate(scenario, controller)
        best_wall = min(best_wall, log.wall_time_s)
        best_solve = min(best_solve, solve_s[0])
    recording = _Recording(controller)
    solve_s[0] = 0.0
    log = simulate(scenario, recording)
    controller_s = recording.step_s - solve_s[0]  # the controller's calls without its MPC steps
    n = log.n_steps
    us = 1e6 / n
    parts = _parts(scenario, log, recording, args.repeats)
    replayed_s = _controller_calls_s(
        controller, [obs for obs, _ in recording.calls], solve_s, args.repeats
    )
    print(
        f"{args.scenario} {args.controller}: {n} plant steps, closed loop "
        f"{log.t_s[-1] / best_wall:.2f}x real time (best of {args.repeats})"
    )
    print(f"  {'closed loop, per plant step':50s} {best_wall * us:7.2f} us")
    print(f"  {'  of which the MPC steps (50 Hz)':50s} {best_solve * us:7.2f} us")
    print(f"  {'  the rest: the 1 kHz work':50s} {(best_wall - best_solve) * us:7.2f} us")
    for name, seconds in parts.items():
        print(f"  {name:50s} {seconds * us:7.2f} us")
    print(f"  {'controller calls without MPC steps (one run)':50s} {controller_s * us:7.2f} us")
    print(f"  {'controller calls without MPC steps (replayed)':50s} {replayed_s * us:7.2f} us")
    print(f"  {'sum of the parts':50s} {sum(parts.values()) * us:7.2f} us")


if __name__ == "__main__":
    main()
