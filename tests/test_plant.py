"""Tests of vampc.sim.plant: the Pinocchio plant's step is Eq. 1 with the contact force (Eq. 10)
integrated by semi-implicit Euler, checked against an independent computation."""

from __future__ import annotations

import numpy as np
import pytest
from paper_case import paper_wall

from vampc.errors import SimulationError
from vampc.model.contact import ContactPlane, Environment
from vampc.model.robot import RobotModel
from vampc.sim.plant import PinocchioPlant

DT_S = 1e-3
K_S, K_D = 1e4, 0.57  # the paper's wall (Section 5.1)


def _tool_at(robot: RobotModel, q: np.ndarray, target_world: np.ndarray) -> np.ndarray:
    """Joint positions that put the tool at ``target_world`` (Newton on the tool position)."""
    for _ in range(30):
        q = q + np.linalg.pinv(robot.ee_jacobian(q)) @ (target_world - robot.ee_position(q))
    np.testing.assert_allclose(robot.ee_position(q), target_world, atol=1e-12)
    return q


def _independent_step(
    robot: RobotModel, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, f_ee: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """ddq = M^-1 (tau - (C dq + G) - J^T f_ee) (Eq. 1), then dq += dt ddq, q += dt dq."""
    mass = robot.mass_matrix(q)
    bias = robot.nonlinear_effects(q, dq)
    ddq = np.linalg.solve(mass, tau - bias - robot.ee_jacobian(q).T @ f_ee)
    dq_next = dq + DT_S * ddq
    return q + DT_S * dq_next, dq_next


@pytest.mark.parametrize("moving_in", [True, False])
def test_two_link_step_in_contact(two_link: RobotModel, moving_in: bool) -> None:
    """2 mm inside the wall x = 1.5 m, moving into it (or out of it, the damper then subtracts)."""
    q = _tool_at(two_link, np.array([0.7293, -1.0687]), np.array([1.502, 0.4, 0.0]))
    dq = np.array([0.3, -0.2]) * (1.0 if moving_in else -1.0)
    v_world = two_link.ee_jacobian(q) @ dq
    # Eq. 10 by hand: the wall's normal is -x, the tool pushes the wall along +x.
    f_ee = np.array([K_S * 0.002 + K_D * v_world[0], 0.0, 0.0])
    assert f_ee[0] > 0.0

    plant = PinocchioPlant(two_link, paper_wall())
    state = plant.reset(q, dq)
    np.testing.assert_allclose(state.contact_force_world_N, f_ee, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(state.tool_position_world_m, [1.502, 0.4, 0.0], atol=1e-12)

    tau = np.array([4.0, -1.5])
    state = plant.step(tau, DT_S)
    q_next, dq_next = _independent_step(two_link, q, dq, tau, f_ee)
    np.testing.assert_allclose(state.dq, dq_next, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(state.q, q_next, rtol=0, atol=1e-12)
    # The same step with RobotModel.forward_dynamics, the function the plant runs.
    ddq = two_link.forward_dynamics(q, dq, tau, f_ee)
    np.testing.assert_allclose(state.dq, dq + DT_S * ddq, rtol=1e-12, atol=1e-12)
    # The new state reports its own contact force (Eq. 10 at the new tool state).
    p_next, v_next = two_link.ee_position(state.q), two_link.ee_jacobian(state.q) @ state.dq
    expected = max(0.0, K_S * (p_next[0] - 1.5) + K_D * v_next[0])
    np.testing.assert_allclose(state.contact_force_world_N, [expected, 0.0, 0.0], rtol=1e-9)
    assert plant.state is state


def test_ur5_step_pressing_on_a_table(ur5: RobotModel) -> None:
    """A spatial arm: the tool 1 mm into a horizontal table, moving along it and into it."""
    table = Environment((ContactPlane((0.0, 0.0, 0.3), (0.0, 0.0, 1.0), K_S, K_D),))
    q0 = np.array([0.0, -1.2, 1.4, -1.77, -1.57, 0.0])
    q = _tool_at(ur5, q0, ur5.ee_position(q0) * np.array([1.0, 1.0, 0.0]) + [0.0, 0.0, 0.299])
    dq = np.array([0.1, -0.05, 0.08, 0.0, 0.02, 0.0])
    v_world = ur5.ee_jacobian(q) @ dq
    f_ee = np.array([0.0, 0.0, -(K_S * 0.001 - K_D * v_world[2])])  # pushes the table down
    assert f_ee[2] < 0.0
    plant = PinocchioPlant(ur5, table)
    np.testing.assert_allclose(plant.reset(q, dq).contact_force_world_N, f_ee, rtol=1e-9)
    tau = ur5.gravity_torque(q) + 0.5
    state = plant.step(tau, DT_S)
    q_next, dq_next = _independent_step(ur5, q, dq, tau, f_ee)
    np.testing.assert_allclose(state.dq, dq_next, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(state.q, q_next, rtol=0, atol=1e-12)


def test_free_space_step_has_no_contact_term(two_link: RobotModel) -> None:
    plant = PinocchioPlant(two_link, Environment(()))
    q, dq, tau = np.array([0.4, 0.3]), np.array([-0.5, 1.0]), np.array([1.0, 2.0])
    state = plant.reset(q, dq)
    np.testing.assert_array_equal(state.contact_force_world_N, np.zeros(3))
    state = plant.step(tau, DT_S)
    q_next, dq_next = _independent_step(two_link, q, dq, tau, np.zeros(3))
    np.testing.assert_allclose(state.dq, dq_next, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(state.q, q_next, rtol=0, atol=1e-12)


@pytest.mark.parametrize("x_m", [1.502, 1.49])
def test_step_is_forward_dynamics_and_euler_bit_for_bit(two_link: RobotModel, x_m: float) -> None:
    """In contact and out of it (no force, so no Jacobian term): the plant's step is exactly
    ``RobotModel.forward_dynamics`` with the state's force and ``dq += dt ddq; q += dt dq``."""
    q = _tool_at(two_link, np.array([0.7293, -1.0687]), np.array([x_m, 0.4, 0.0]))
    dq, tau = np.array([0.3, -0.2]), np.array([4.0, -1.5])
    plant = PinocchioPlant(two_link, paper_wall())
    state = plant.reset(q, dq)
    assert (state.contact_force_world_N[0] > 0.0) == (x_m > 1.5)
    for _ in range(3):
        force, q, dq = state.contact_force_world_N, state.q, state.dq
        dq_next = dq + DT_S * two_link.forward_dynamics(q, dq, tau, force)
        q_next = q + DT_S * dq_next
        state = plant.step(tau, DT_S)
        np.testing.assert_array_equal(state.dq, dq_next)
        np.testing.assert_array_equal(state.q, q_next)
        assert state.q is not q and state.dq is not dq  # fresh arrays


def test_plant_needs_a_valid_reset(two_link: RobotModel) -> None:
    plant = PinocchioPlant(two_link, paper_wall())
    with pytest.raises(SimulationError, match="reset"):
        plant.step(np.zeros(2), DT_S)
    with pytest.raises(SimulationError, match="q0 must be 2 finite values"):
        plant.reset(np.zeros(3), np.zeros(2))
    with pytest.raises(SimulationError, match="dq0 must be 2 finite values"):
        plant.reset(np.zeros(2), [np.nan, 0.0])
