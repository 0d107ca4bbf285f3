"""Per-plant-step cost of the 1 kHz loop, part by part (docs/performance.md "The 1 kHz loop").

Usage::

    PYTHONPATH=. python benchmarks/loop_breakdown.py [SCENARIO] [CONTROLLER] [--repeats R]

The closed loop is run ``R`` times and its best wall time kept, with the MPC steps (their
``MPCStep.wall_time_ms``, through the controller's ``on_step`` hook) counted apart: what remains
is the work done at every plant step. One more run records what each part of the loop saw (the
controller's observations and outputs through a delegating controller, the states and torques
from the log); then each part is run again on its recorded sequence, ``R`` times from a fresh
state (reset plant, sensors and admittance), and the best time is kept (the least noisy
measurement on a shared machine).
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
from vampc.controllers.mpc.controller import MPCController, MPCStep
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
    plans = [out.info.get("planned_acceleration_rad_s2") for _, out in calls]
    inputs = [(obs, u) for (obs, _), u in zip(calls, plans, strict=True) if u is not None]
    if len(inputs) == len(calls):  # an MPC: its torque generator on the plans it held
        generator = TorqueGenerator(context.robot, context.torque_limit_Nm)
        parts["torque generator"] = _best_s(
            lambda: [generator.torque(o.q, o.dq, u, o.force_world_N) for o, u in inputs],
            None,
            repeats,
        )
    admittance = getattr(recording.inner, "admittance", None)
    if isinstance(admittance, VisualAdmittance):
        parts["visual admittance (its 50 Hz image map included)"] = _best_s(
            lambda: [admittance.update(obs, dt) for obs in observations],
            admittance.reset,
            repeats,
        )
    return parts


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
    print(f"  {'sum of the parts':50s} {sum(parts.values()) * us:7.2f} us")


if __name__ == "__main__":
    main()
