"""Cross-checks of the MuJoCo plant (vampc.sim.mujoco_plant) against the Pinocchio plant and the
scenario's contact model (docs/theory.md, "The MuJoCo plant").

Free space: both plants integrate ``dq += dt ddq; q += dt dq`` (MuJoCo's Euler integrator is
this semi-implicit scheme; no joint damping here, so nothing is implicit), so the trajectories
differ only by the forward dynamics' rounding (ABA vs MuJoCo's CRB + LDL^T, and the 1e-10
``boundinertia`` of the two-link's point masses), amplified over 1000 steps. Measured: 5e-9 rad
(two-link) and 7e-9 rad (UR5). A different scheme (explicit Euler, RK4) would differ by
O(dt) = O(1e-3) rad over 1 s, so the bound :data:`FREE_SPACE_TOL_RAD` = 1e-6 rad separates the
two by three orders of magnitude.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from conftest import scenario_dict
from paper_case import paper_wall

from vampc.analysis.metrics import compute_metrics
from vampc.errors import ConfigError, SimulationError
from vampc.model.contact import ContactPlane, Environment
from vampc.model.robot import RobotModel
from vampc.scenario.load import Scenario, scenario_from_config
from vampc.scenario.schema import parse_scenario_dict
from vampc.sim.loop import simulate
from vampc.sim.mujoco_plant import MujocoPlant
from vampc.sim.plant import PinocchioPlant

DT_S = 1e-3
FREE_SPACE_TOL_RAD = 1e-6
K_S, K_D = 1e4, 0.57  # the paper's wall
DELTA_F_N = 0.5  # force_tolerance_N of the paper scenario


def _scenario(base: str, **changes: Any) -> Scenario:
    """A shipped scenario with dotted-key changes (``simulation.engine``), built in memory."""
    data = scenario_dict(base)
    for key, value in changes.items():
        *path, last = key.split(".")
        node = data
        for part in path:
            node = node[int(part)] if isinstance(node, list) else node.setdefault(part, {})
        node[last] = value
    return scenario_from_config(parse_scenario_dict(data))


def _tool_at(robot: RobotModel, q: np.ndarray, target_world: np.ndarray) -> np.ndarray:
    """Joint positions that put the tool at ``target_world`` (Newton on the tool position)."""
    for _ in range(30):
        q = q + np.linalg.pinv(robot.ee_jacobian(q)) @ (target_world - robot.ee_position(q))
    np.testing.assert_allclose(robot.ee_position(q), target_world, atol=1e-12)
    return q


@pytest.mark.parametrize("name", ["two_link", "ur5", "panda"])
def test_tool_pose_matches_pinocchio(name: str, two_link: RobotModel, ur5: RobotModel) -> None:
    robot = {"two_link": two_link, "ur5": ur5}.get(name) or RobotModel.from_example_robot_data(
        "panda"
    )
    mujoco_plant = MujocoPlant(robot, Environment())
    pinocchio_plant = PinocchioPlant(robot, Environment())
    assert mujoco_plant.n == robot.n  # locked joints (the Panda's fingers) removed
    rng = np.random.default_rng(1)
    lower = np.maximum(robot.limits.position_lower_rad, -3.0)
    upper = np.minimum(robot.limits.position_upper_rad, 3.0)
    for _ in range(5):
        q = rng.uniform(lower, upper)
        a = mujoco_plant.reset(q, np.zeros(robot.n))
        b = pinocchio_plant.reset(q, np.zeros(robot.n))
        np.testing.assert_allclose(a.tool_position_world_m, b.tool_position_world_m, atol=1e-12)
        np.testing.assert_allclose(a.tool_rotation_world, b.tool_rotation_world, atol=1e-12)
        np.testing.assert_array_equal(a.contact_force_world_N, np.zeros(3))


def test_urdf_joint_damping_is_honoured() -> None:
    """The Panda URDF's ``<dynamics damping="0.003">`` reaches MuJoCo (Pinocchio ignores it)."""
    plant = MujocoPlant(RobotModel.from_example_robot_data("panda"), Environment())
    np.testing.assert_allclose(plant.model.dof_damping, 0.003)


@pytest.mark.parametrize("name", ["two_link", "ur5"])
def test_free_space_trajectories_agree(name: str, two_link: RobotModel, ur5: RobotModel) -> None:
    """Gravity compensation at q0 plus M(q0) times a 1 Hz, 5 rad/s^2 sinusoid for 1 s: the arm
    swings within its joint limits (which MuJoCo enforces and the Pinocchio plant does not)."""
    robot = two_link if name == "two_link" else ur5
    q0 = (
        np.array([0.4, -0.9]) if name == "two_link" else np.array([0.3, -1.2, 1.0, -1.0, -1.4, 0.2])
    )
    plants = [MujocoPlant(robot, Environment()), PinocchioPlant(robot, Environment())]
    states = [plant.reset(q0, np.zeros(robot.n)) for plant in plants]
    g0, shaping = robot.gravity_torque(q0), robot.mass_matrix(q0) @ np.full(robot.n, 5.0)
    diff = 0.0
    for i in range(1000):
        tau = g0 + np.sin(2.0 * np.pi * i * DT_S) * shaping
        states = [plant.step(tau, DT_S) for plant in plants]
        diff = max(diff, float(np.abs(states[0].q - states[1].q).max()))
    assert np.abs(states[1].q - q0).max() > 0.1  # the arm moved
    print(f"max |q_mujoco - q_pinocchio| = {diff:.3g} rad")
    assert diff < FREE_SPACE_TOL_RAD


@pytest.mark.parametrize("friction", [0.0, 0.3])
def test_static_press_gives_the_plane_stiffness(two_link: RobotModel, friction: float) -> None:
    """Gravity compensation + J^T F into the wall x = 1.5 m, joint damping to come to rest:
    the slope of the contact force over the penetration (5, 10, 20 N) is K_S within 5 %."""
    plant = MujocoPlant(two_link, paper_wall(), friction=[friction])
    q0 = _tool_at(two_link, np.array([-0.2, 1.0]), np.array([1.5, 0.4, 0.0]))
    penetration, force = [], []
    for push_N in (5.0, 10.0, 20.0):
        state = plant.reset(q0, np.zeros(2))
        for _ in range(3000):
            tau = two_link.gravity_torque(state.q) - 2.0 * state.dq
            tau += two_link.ee_jacobian(state.q).T @ np.array([push_N, 0.0, 0.0])
            state = plant.step(tau, DT_S)
        assert np.abs(state.dq).max() < 1e-4  # at rest
        penetration.append(state.tool_position_world_m[0] - 1.5)
        force.append(state.contact_force_world_N)
    force_N = np.array(force)
    np.testing.assert_allclose(force_N[:, 0], [5.0, 10.0, 20.0], rtol=1e-3)  # on the wall, +x
    np.testing.assert_allclose(force_N[:, 1:], 0.0, atol=1e-3)
    slope = np.polyfit(penetration, force_N[:, 0], 1)[0]
    assert slope == pytest.approx(K_S, rel=0.05)


def test_contact_force_points_into_the_wall_and_vanishes_outside(two_link: RobotModel) -> None:
    plant = MujocoPlant(two_link, Environment((ContactPlane((1.5, 0, 0), (-1, 0, 0), K_S, K_D),)))
    inside = _tool_at(two_link, np.array([-0.2, 1.0]), np.array([1.502, 0.4, 0.0]))
    outside = _tool_at(two_link, np.array([-0.2, 1.0]), np.array([1.499, 0.4, 0.0]))
    f_in = plant.reset(inside, np.zeros(2)).contact_force_world_N
    assert f_in[0] > 0.0 and abs(f_in[1]) < 1e-9
    np.testing.assert_array_equal(plant.reset(outside, np.zeros(2)).contact_force_world_N, 0.0)


def test_bad_friction_and_state_are_refused(two_link: RobotModel) -> None:
    with pytest.raises(SimulationError, match="friction"):
        MujocoPlant(two_link, paper_wall(), friction=[-0.1])
    with pytest.raises(SimulationError, match="friction"):
        MujocoPlant(two_link, paper_wall(), friction=[0.1, 0.2])
    plant = MujocoPlant(two_link, paper_wall())
    with pytest.raises(SimulationError, match="reset"):
        plant.step(np.zeros(2), DT_S)
    with pytest.raises(SimulationError, match="finite"):
        plant.reset([np.nan, 0.0], [0.0, 0.0])


def test_friction_needs_the_mujoco_engine() -> None:
    with pytest.raises(ConfigError, match="MuJoCo") as info:
        _scenario("two_link_paper", **{"environment.planes.0.friction": 0.3})
    assert info.value.key == "environment.planes.0.friction"


def test_paper_claims_hold_on_the_mujoco_plant() -> None:
    """Section 5.2 for ``proposed`` with ``simulation.engine: mujoco``, the bounds of
    tests/test_paper_claims.py: force overshoot within delta_f (5 mN residue), torque within
    the limits, image bounds kept, convergence within 1 s, 10 N tracked."""
    scenario = _scenario("two_link_paper", **{"simulation.engine": "mujoco"})
    log = simulate(scenario, "proposed")
    m = compute_metrics(log, scenario)
    assert m["force_overshoot_N"] <= DELTA_F_N + 5e-3
    assert m["max_commanded_torque_Nm"] <= 20.0
    assert m["torque_limit_violation_Nm"] == 0.0
    assert m["image_bound_violation_px"] == 0.0
    assert m["convergence_time_s"] is not None and m["convergence_time_s"] <= 1.0
    t, fn = log.t_s, log.normal_force_N
    window = (t >= 3.0) & (t < 3.8)
    assert abs(fn[window].mean() - 10.0) < 1.0


def test_sliding_friction_is_mu_times_the_normal_force(two_link: RobotModel) -> None:
    """Press 10 N into the wall and push 5 N along it (more than mu F_n = 3 N): the tool slides
    and the tangential force on the wall is mu F_n (Coulomb), along the motion."""
    plant = MujocoPlant(two_link, paper_wall(), friction=[0.3])
    state = plant.reset(
        _tool_at(two_link, np.array([-0.2, 1.0]), np.array([1.501, 0.4, 0.0])), np.zeros(2)
    )
    ratios = []
    for i in range(90):  # the first 90 ms: the tool stays on the wall (later the arm's motion
        # lifts it off now and then)
        tau = two_link.gravity_torque(state.q) - 2.0 * state.dq
        tau += two_link.ee_jacobian(state.q).T @ np.array([10.0, 5.0, 0.0])
        state = plant.step(tau, DT_S)
        if i >= 20:
            f = state.contact_force_world_N
            assert f[0] > 1.0  # in contact
            ratios.append(f[1] / f[0])
    assert state.dq @ two_link.ee_jacobian(state.q)[1] > 0.0  # sliding along +y
    np.testing.assert_allclose(ratios, 0.3, rtol=0.02)
