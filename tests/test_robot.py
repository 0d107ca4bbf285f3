"""Tests of vampc.model.robot: the two-link arm against Eq. 29, kinematics by finite differences."""

from __future__ import annotations

from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

from vampc.errors import RobotModelError
from vampc.model.robot import JointLimits, RobotModel, example_robot_data_urdf

TWO_LINK_URDF = Path(__file__).resolve().parents[1] / "robots" / "two_link" / "two_link.urdf"

# Table 1
M1, M2, L1, L2, LC1, LC2, G = 1.5, 1.0, 1.0, 0.8, 0.5, 0.4, 9.81


@pytest.fixture(scope="module")
def panda() -> RobotModel:
    return RobotModel.from_example_robot_data("panda")


def random_states(rng: np.random.Generator, robot: RobotModel, count: int):
    for _ in range(count):
        yield robot.random_configuration(rng), rng.uniform(-2.0, 2.0, robot.n)


# ---------------------------------------------------------------- Eq. 29 closed form


def eq29(q: np.ndarray, dq: np.ndarray) -> dict[str, np.ndarray]:
    q1, q2 = q
    qs = q1 + q2
    m11 = M1 * LC1**2 + M2 * (L1**2 + LC2**2 + 2 * L1 * LC2 * np.cos(q2))
    m12 = M2 * (LC2**2 + L1 * LC2 * np.cos(q2))
    m22 = M2 * LC2**2
    p1 = M2 * L1 * LC2 * np.sin(q2)
    p2 = M1 * LC1 + M2 * L1
    p3 = M2 * LC2
    # Second row of C corrected to [+p1 dq1, 0] (docs/paper_notes.md, "Section 5 geometry").
    c = np.array([[-p1 * dq[1], -p1 * (dq[0] + dq[1])], [p1 * dq[0], 0.0]])
    g = np.array([p2 * G * np.cos(q1) + p3 * G * np.cos(qs), p3 * G * np.cos(qs)])
    jac = np.array(
        [
            [-L1 * np.sin(q1) - L2 * np.sin(qs), -L2 * np.sin(qs)],
            [L1 * np.cos(q1) + L2 * np.cos(qs), L2 * np.cos(qs)],
            [0.0, 0.0],
        ]
    )
    pos = np.array([L1 * np.cos(q1) + L2 * np.cos(qs), L1 * np.sin(q1) + L2 * np.sin(qs), 0.0])
    return {"M": np.array([[m11, m12], [m12, m22]]), "C": c, "G": g, "J": jac, "p": pos}


def test_two_link_matches_eq29(two_link: RobotModel) -> None:
    rng = np.random.default_rng(0)
    for q, dq in random_states(rng, two_link, 20):
        ref = eq29(q, dq)
        np.testing.assert_allclose(two_link.mass_matrix(q), ref["M"], atol=1e-9)
        np.testing.assert_allclose(two_link.gravity_torque(q), ref["G"], atol=1e-9)
        np.testing.assert_allclose(
            two_link.nonlinear_effects(q, dq) - two_link.gravity_torque(q),
            ref["C"] @ dq,
            atol=1e-9,
        )
        np.testing.assert_allclose(two_link.coriolis_matrix(q, dq) @ dq, ref["C"] @ dq, atol=1e-9)
        np.testing.assert_allclose(two_link.coriolis_matrix(q, dq), ref["C"], atol=1e-9)
        np.testing.assert_allclose(two_link.ee_jacobian(q), ref["J"], atol=1e-9)
        np.testing.assert_allclose(two_link.ee_position(q), ref["p"], atol=1e-9)


def test_two_link_basics(two_link: RobotModel) -> None:
    assert two_link.n == two_link.nq == two_link.nv == 2
    assert two_link.joint_names == ("joint1", "joint2")
    assert two_link.ee_frame == "tool"
    assert two_link.ee_frame_id == two_link.frame_id("tool")
    np.testing.assert_allclose(two_link.gravity_world, [0.0, -9.81, 0.0])
    # Table 1 start: q(0) = (pi/3, -pi/3) puts the tip at (1.300, 0.866) m.
    np.testing.assert_allclose(
        two_link.ee_position([np.pi / 3, -np.pi / 3]), [1.3, np.sqrt(3) / 2, 0.0], atol=1e-12
    )
    q_start = np.array([np.pi / 3, -np.pi / 3])
    np.testing.assert_allclose(
        two_link.ee_position_unchecked(q_start), [1.3, np.sqrt(3) / 2, 0.0], atol=1e-12
    )
    m = two_link.mass_matrix([0.1, 0.2])
    np.testing.assert_array_equal(m, m.T)
    np.testing.assert_allclose(two_link.integrate([0.1, 0.2], [1.0, -2.0], 0.5), [0.6, -0.8])


# ---------------------------------------------------------------- dynamics


@pytest.mark.parametrize("name", ["two_link", "ur5", "panda"])
def test_forward_inverse_round_trip(name: str, request: pytest.FixtureRequest) -> None:
    robot: RobotModel = request.getfixturevalue(name)
    rng = np.random.default_rng(1)
    for q, dq in random_states(rng, robot, 5):
        ddq = rng.uniform(-3.0, 3.0, robot.n)
        f_ee = rng.uniform(-10.0, 10.0, 3)
        tau = robot.inverse_dynamics(q, dq, ddq, f_ee)
        expected = (
            robot.mass_matrix(q) @ ddq
            + robot.nonlinear_effects(q, dq)
            + robot.ee_jacobian(q).T @ f_ee  # Eq. 1: + J^T F_e
        )
        np.testing.assert_allclose(tau, expected, atol=1e-9)
        np.testing.assert_allclose(robot.forward_dynamics(q, dq, tau, f_ee), ddq, atol=1e-8)
        tau0 = robot.inverse_dynamics(q, dq, ddq)
        np.testing.assert_allclose(robot.forward_dynamics(q, dq, tau0), ddq, atol=1e-8)
        np.testing.assert_allclose(tau - tau0, robot.ee_jacobian(q).T @ f_ee, atol=1e-9)


def test_coriolis_skew_symmetry(ur5: RobotModel) -> None:
    rng = np.random.default_rng(2)
    q, dq = next(random_states(rng, ur5, 1))
    h = 1e-6
    m_dot = (ur5.mass_matrix(q + h * dq) - ur5.mass_matrix(q - h * dq)) / (2 * h)
    n = m_dot - 2 * ur5.coriolis_matrix(q, dq)
    np.testing.assert_allclose(n, -n.T, atol=1e-6)
    np.testing.assert_allclose(
        ur5.coriolis_matrix(q, dq) @ dq + ur5.gravity_torque(q),
        ur5.nonlinear_effects(q, dq),
        atol=1e-9,
    )


# ---------------------------------------------------------------- kinematics vs finite differences

H = 1e-6
OFFSET = np.array([0.05, -0.03, 0.12])


def fd_jacobian(func, q: np.ndarray) -> np.ndarray:
    cols = []
    for i in range(q.size):
        e = np.zeros(q.size)
        e[i] = H
        cols.append((func(q + e) - func(q - e)) / (2 * H))
    return np.stack(cols, axis=1)


@pytest.mark.parametrize("name", ["two_link", "ur5", "panda"])
def test_jacobians_vs_finite_differences(name: str, request: pytest.FixtureRequest) -> None:
    robot: RobotModel = request.getfixturevalue(name)
    rng = np.random.default_rng(3)
    frame = robot.ee_frame_id
    for q, _ in random_states(rng, robot, 3):
        np.testing.assert_allclose(
            robot.ee_jacobian(q), fd_jacobian(robot.ee_position, q), atol=1e-8
        )
        np.testing.assert_allclose(
            robot.point_jacobian(q, robot.ee_frame, OFFSET),
            fd_jacobian(lambda x: robot.point_position(x, robot.ee_frame, OFFSET), q),
            atol=1e-8,
        )
        full = robot.frame_jacobian(q, frame)
        np.testing.assert_allclose(full[:3], robot.ee_jacobian(q), atol=1e-12)
        # Angular part: world angular velocity from the log map of R(q + h e_i) R(q - h e_i)^T.
        angular = np.zeros((3, robot.n))
        for i in range(robot.n):
            e = np.zeros(robot.n)
            e[i] = H
            r_plus = robot.frame_placement(q + e, frame)[0]
            r_minus = robot.frame_placement(q - e, frame)[0]
            angular[:, i] = pin.log3(r_plus @ r_minus.T) / (2 * H)
        np.testing.assert_allclose(full[3:], angular, atol=1e-8)


@pytest.mark.parametrize("name", ["two_link", "ur5", "panda"])
def test_drifts_vs_finite_differences(name: str, request: pytest.FixtureRequest) -> None:
    robot: RobotModel = request.getfixturevalue(name)
    rng = np.random.default_rng(4)
    frame = robot.ee_frame
    for q, dq in random_states(rng, robot, 3):
        # Along q(t) = q + t dq (ddq = 0): drift = d/dt (J(q(t)) dq) = d^2 p / dt^2 at t = 0.
        np.testing.assert_allclose(
            robot.ee_jacobian_dot_times_dq(q, dq),
            (robot.ee_jacobian(q + H * dq) @ dq - robot.ee_jacobian(q - H * dq) @ dq) / (2 * H),
            atol=1e-7,
        )
        np.testing.assert_allclose(
            robot.frame_drift(q, dq, frame),
            (
                robot.frame_jacobian(q + H * dq, frame) @ dq
                - robot.frame_jacobian(q - H * dq, frame) @ dq
            )
            / (2 * H),
            atol=1e-7,
        )

        def pos(t: float, q=q, dq=dq) -> np.ndarray:
            return robot.point_position(q + t * dq, frame, OFFSET)

        h2 = 1e-4
        second = (pos(h2) - 2 * pos(0.0) + pos(-h2)) / h2**2
        drift = robot.point_drift(q, dq, frame, OFFSET)
        np.testing.assert_allclose(drift, second, atol=1e-4)
        np.testing.assert_allclose(
            drift,
            (
                robot.point_jacobian(q + H * dq, frame, OFFSET) @ dq
                - robot.point_jacobian(q - H * dq, frame, OFFSET) @ dq
            )
            / (2 * H),
            atol=1e-7,
        )


def test_point_helpers_at_zero_offset(ur5: RobotModel) -> None:
    q = np.array([0.1, -1.0, 1.2, -0.4, 0.7, 0.3])
    dq = np.array([0.5, -0.2, 0.3, 1.0, -0.8, 0.4])
    zero = np.zeros(3)
    np.testing.assert_allclose(ur5.point_position(q, "tool0", zero), ur5.ee_position(q))
    np.testing.assert_allclose(ur5.point_jacobian(q, "tool0", zero), ur5.ee_jacobian(q))
    np.testing.assert_allclose(
        ur5.point_drift(q, dq, "tool0", zero), ur5.ee_jacobian_dot_times_dq(q, dq), atol=1e-12
    )
    rotation, position = ur5.frame_placement(q, "tool0")
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(
        ur5.point_position(q, "tool0", OFFSET), position + rotation @ OFFSET, atol=1e-12
    )


@pytest.mark.parametrize("name", ["two_link", "ur5"])
def test_unchecked_paths_are_the_checked_methods(name: str, request: pytest.FixtureRequest) -> None:
    """The loop's *_unchecked calls (plant, torque generator) give the public methods' values."""
    robot: RobotModel = request.getfixturevalue(name)
    rng = np.random.default_rng(7)
    for q, dq in random_states(rng, robot, 3):
        ddq, tau = rng.uniform(-3.0, 3.0, robot.n), rng.uniform(-5.0, 5.0, robot.n)
        f_ee = rng.uniform(-10.0, 10.0, 3)
        for f in (None, f_ee):
            np.testing.assert_array_equal(
                robot.forward_dynamics_unchecked(q, dq, tau, f),
                robot.forward_dynamics(list(q), list(dq), list(tau), f),
            )
            np.testing.assert_array_equal(
                robot.inverse_dynamics_unchecked(q, dq, ddq, f),
                robot.inverse_dynamics(list(q), list(dq), list(ddq), f),
            )
        rotation, position, velocity = robot.ee_pose_velocity(q, dq)
        unchecked = robot.ee_pose_velocity_unchecked(q, dq)
        for a, b in zip(unchecked, (rotation, position, velocity), strict=True):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_allclose(rotation, robot.frame_placement(q, robot.ee_frame)[0], atol=1e-9)
        np.testing.assert_allclose(position, robot.ee_position(q), atol=1e-12)
        np.testing.assert_allclose(velocity, robot.ee_jacobian(q) @ dq, atol=1e-12)
    with pytest.raises(RobotModelError, match=r"dq must have shape"):
        robot.ee_pose_velocity(np.zeros(robot.n), np.zeros(robot.n + 1))
    with pytest.raises(RobotModelError, match=r"f_ee must have shape \(3,\)"):
        robot.inverse_dynamics(np.zeros(robot.n), np.zeros(robot.n), np.zeros(robot.n), [0.0])


# ---------------------------------------------------------------- limits


def test_limits_from_urdf(two_link: RobotModel, ur5: RobotModel, panda: RobotModel) -> None:
    limits = two_link.limits
    assert isinstance(limits, JointLimits)
    np.testing.assert_allclose(limits.position_lower_rad, [-np.pi, -np.pi])
    np.testing.assert_allclose(limits.position_upper_rad, [np.pi, np.pi])
    np.testing.assert_allclose(limits.velocity_limit_rad_s, [10.0, 10.0])
    np.testing.assert_allclose(limits.torque_limit_Nm, [20.0, 20.0])
    np.testing.assert_allclose(ur5.limits.torque_limit_Nm, [150, 150, 150, 28, 28, 28])
    assert panda.n == 7
    assert panda.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    np.testing.assert_allclose(panda.limits.torque_limit_Nm, [87, 87, 87, 87, 12, 12, 12])
    with pytest.raises(ValueError):
        limits.torque_limit_Nm[0] = 1.0  # read-only


def test_limits_overridden() -> None:
    robot = RobotModel.from_urdf(
        TWO_LINK_URDF,
        "tool",
        limits={"torque_limit_Nm": 15.0, "position_lower_rad": [-1.0, -2.0]},
    )
    np.testing.assert_allclose(robot.limits.torque_limit_Nm, [15.0, 15.0])
    np.testing.assert_allclose(robot.limits.position_lower_rad, [-1.0, -2.0])
    np.testing.assert_allclose(robot.limits.velocity_limit_rad_s, [10.0, 10.0])
    rng = np.random.default_rng(5)
    for _ in range(20):
        q = robot.random_configuration(rng)
        assert np.all(q >= [-1.0, -2.0]) and np.all(q <= np.pi)
    with pytest.raises(RobotModelError, match="unknown joint limit key"):
        RobotModel.from_urdf(TWO_LINK_URDF, "tool", limits={"torque_Nm": 1.0})
    with pytest.raises(RobotModelError, match="length 2"):
        RobotModel.from_urdf(TWO_LINK_URDF, "tool", limits={"torque_limit_Nm": [1.0, 2.0, 3.0]})
    with pytest.raises(RobotModelError, match="positive"):
        RobotModel.from_urdf(TWO_LINK_URDF, "tool", limits={"velocity_limit_rad_s": 0.0})
    with pytest.raises(RobotModelError, match="must not exceed"):
        RobotModel.from_urdf(TWO_LINK_URDF, "tool", limits={"position_lower_rad": 4.0})


def test_zero_effort_and_velocity_become_infinite(tmp_path: Path) -> None:
    text = TWO_LINK_URDF.read_text().replace('effort="20" velocity="10"', 'effort="0" velocity="0"')
    urdf = tmp_path / "unlimited.urdf"
    urdf.write_text(text)
    robot = RobotModel.from_urdf(urdf, "tool")
    assert np.all(np.isinf(robot.limits.torque_limit_Nm))
    assert np.all(np.isinf(robot.limits.velocity_limit_rad_s))


# ---------------------------------------------------------------- example-robot-data, reduction


def test_example_robot_data_urdf() -> None:
    urdf, package_dirs = example_robot_data_urdf("ur5")
    assert urdf.is_file() and urdf.name == "ur5_robot.urdf"
    assert (Path(package_dirs[0]) / "example-robot-data" / "robots").is_dir()
    # The file is one the example-robot-data distribution itself installed.
    installed = metadata.distribution("example-robot-data").files or []
    assert any(Path(str(f.locate())).resolve() == urdf.resolve() for f in installed)


def test_locked_joints(panda: RobotModel) -> None:
    opened = RobotModel.from_example_robot_data(
        "panda", "panda_hand_tcp", locked_q={"panda_finger_joint1": 0.04}
    )
    assert opened.n == 7 and opened.ee_frame == "panda_hand_tcp"
    q = np.zeros(7)
    assert not np.allclose(opened.ee_position(q), panda.ee_position(q))
    arm = RobotModel.from_example_robot_data("ur5", active_joints=["shoulder_pan_joint"])
    assert arm.n == 1 and arm.joint_names == ("shoulder_pan_joint",)
    with pytest.raises(RobotModelError, match="active joint"):
        RobotModel.from_example_robot_data("panda", locked_q={"panda_joint1": 0.1})


# ---------------------------------------------------------------- error paths


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(RobotModelError, match=r"nope\.urdf.*not found"):
        RobotModel.from_urdf(tmp_path / "nope.urdf", "tool")


def test_broken_urdf(tmp_path: Path) -> None:
    urdf = tmp_path / "broken.urdf"
    urdf.write_text('<robot name="broken"><link name=')
    with pytest.raises(
        RobotModelError, match=r"broken\.urdf: the URDF is not well-formed XML \(.* line 1"
    ) as info:
        RobotModel.from_urdf(urdf, "tool")
    assert info.value.__cause__ is not None
    assert info.value.argument == "urdf_path"


def test_continuous_joint_refused(tmp_path: Path) -> None:
    urdf = tmp_path / "continuous.urdf"
    urdf.write_text(TWO_LINK_URDF.read_text().replace('type="revolute"', 'type="continuous"', 1))
    with pytest.raises(RobotModelError, match=r"continuous\.urdf.*joint1"):
        RobotModel.from_urdf(urdf, "tool")
    # Locking the offending joint makes the model acceptable.
    robot = RobotModel.from_urdf(urdf, "tool", active_joints=["joint2"])
    assert robot.joint_names == ("joint2",)


def test_unknown_frame(two_link: RobotModel) -> None:
    with pytest.raises(RobotModelError, match=r"two_link\.urdf.*unknown end-effector.*link2"):
        RobotModel.from_urdf(TWO_LINK_URDF, "flange")
    with pytest.raises(RobotModelError, match=r"unknown frame 'flange'.*tool"):
        two_link.frame_id("flange")
    with pytest.raises(RobotModelError, match="out of range"):
        two_link.frame_jacobian(np.zeros(2), 999)


def test_unknown_joint() -> None:
    with pytest.raises(RobotModelError, match=r"two_link\.urdf.*unknown joint.*elbow"):
        RobotModel.from_urdf(TWO_LINK_URDF, "tool", active_joints=["joint1", "elbow"])


def test_wrong_shapes(two_link: RobotModel) -> None:
    with pytest.raises(RobotModelError, match=r"q must have shape \(2,\), got \(3,\)"):
        two_link.mass_matrix(np.zeros(3))
    with pytest.raises(RobotModelError, match=r"dq must have shape \(2,\)"):
        two_link.nonlinear_effects(np.zeros(2), np.zeros((2, 1)))
    with pytest.raises(RobotModelError, match=r"f_ee must have shape \(3,\)"):
        two_link.forward_dynamics(np.zeros(2), np.zeros(2), np.zeros(2), f_ee=np.zeros(2))
    with pytest.raises(RobotModelError, match=r"offset_frame must have shape \(3,\)"):
        two_link.point_position(np.zeros(2), "tool", [0.0, 1.0])
    with pytest.raises(RobotModelError, match="gravity_world"):
        RobotModel.from_urdf(TWO_LINK_URDF, "tool", gravity_world=(0.0, -9.81))


def test_unknown_example_robot() -> None:
    with pytest.raises(RobotModelError, match=r"unknown example robot 'talos'.*panda.*ur5"):
        RobotModel.from_example_robot_data("talos")
    with pytest.raises(RobotModelError, match="supported: panda, ur5"):
        example_robot_data_urdf("kuka")


@pytest.mark.parametrize(
    ("kwargs", "argument", "match"),
    [
        ({"gravity_world": (0.0, float("nan"), 0.0)}, "gravity_world", r"gravity_world must be 3"),
        ({"gravity_world": (0.0, 1.0)}, "gravity_world", r"gravity_world must be 3"),
        ({"active_joints": ["elbow"]}, "active_joints", r"unknown joint\(s\) \['elbow'\]"),
        ({"locked_q": {"joint1": 0.1}}, "locked_q", r"no joint is locked"),
        (
            {"active_joints": ["joint1"], "locked_q": {"joint2": [0.1, 0.2]}},
            "locked_q",
            r"locked_q\['joint2'\] must have 1 value",
        ),
        (
            {"limits": {"torque_limit_Nm": [1.0, 2.0, 3.0]}},
            "limits.torque_limit_Nm",
            r"length 2",
        ),
        ({"limits": {"torque_limit_Nm": 0.0}}, "limits.torque_limit_Nm", r"must be positive"),
        (
            {"limits": {"velocity_limit_rad_s": float("nan")}},
            "limits.velocity_limit_rad_s",
            r"NaN",
        ),
        (
            {"limits": {"position_upper_rad": -4.0}},
            "limits.position_upper_rad",
            r"position_lower_rad must not exceed position_upper_rad",
        ),
        ({"limits": {"bogus": 1.0}}, "limits", r"unknown joint limit key"),
    ],
)
def test_errors_name_the_argument_at_fault(
    kwargs: dict[str, Any], argument: str, match: str
) -> None:
    """The scenario loader maps ``RobotModelError.argument`` onto the scenario key."""
    with pytest.raises(RobotModelError, match=match) as info:
        RobotModel.from_urdf(TWO_LINK_URDF, "tool", **kwargs)
    assert info.value.argument == argument
    assert str(info.value).startswith(f"{TWO_LINK_URDF}: ")


def test_unknown_ee_frame_names_the_argument() -> None:
    with pytest.raises(RobotModelError, match=r"unknown end-effector frame 'hand'") as info:
        RobotModel.from_urdf(TWO_LINK_URDF, "hand")
    assert info.value.argument == "ee_frame"


def test_urdf_limits_that_cross_blame_the_file(tmp_path: Path) -> None:
    urdf = tmp_path / "crossed.urdf"
    text = TWO_LINK_URDF.read_text().replace('lower="-3.141592653589793"', 'lower="4"', 1)
    urdf.write_text(text)
    with pytest.raises(RobotModelError, match=r"joint 'joint1' has lower limit 4.0") as info:
        RobotModel.from_urdf(urdf, "tool")
    assert info.value.argument == "urdf_path"
