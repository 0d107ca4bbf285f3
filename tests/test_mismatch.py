"""Tests of model mismatch: vampc.model.mismatch and the scenario's ``controller_model:`` section.

The plant, the sensors, s_d and the metrics keep the true models; the controller's context gets
the mismatched ones. Expectations are closed forms (Eq. 29's mass matrix, the pinhole projection
of Eq. 2, the plane of Eq. 10), not the code under test.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
import yaml
from conftest import SCENARIO_DIR, TWO_LINK_URDF, scenario_dict
from scenario_overrides import apply_overrides

from vampc.analysis.metrics import compute_metrics
from vampc.controllers.base import controller_names
from vampc.errors import ConfigError, ControllerError
from vampc.model.contact import ContactPlane, Environment
from vampc.model.mismatch import offset_camera, offset_environment, scaled_link_inertias
from vampc.model.robot import RobotModel
from vampc.scenario.load import Scenario, load_scenario, scenario_from_mapping
from vampc.scenario.schema import ControllerModelConfig
from vampc.sim.loop import build_controller, controller_context, simulate
from vampc.sweep.metrics import flatten_metrics, is_metric_column

# Eq. 29 / Table 1: m1, m2 (kg), l1 (m), lc1, lc2 (m); the links are point masses.
M1, M2, L1, LC1, LC2 = 1.5, 1.0, 1.0, 0.5, 0.4
G_Y = 9.81


def two_link_mass_matrix(q: np.ndarray, mass_scale: float = 1.0) -> np.ndarray:
    """Eq. 29's M(q) of the point-mass two-link arm with both masses scaled."""
    m1, m2 = M1 * mass_scale, M2 * mass_scale
    c2 = math.cos(q[1])
    m11 = m1 * LC1**2 + m2 * (L1**2 + LC2**2 + 2 * L1 * LC2 * c2)
    m12 = m2 * (LC2**2 + L1 * LC2 * c2)
    return np.array([[m11, m12], [m12, m2 * LC2**2]])


def two_link_gravity(q: np.ndarray, mass_scale: float = 1.0) -> np.ndarray:
    """Eq. 29's G(q) (gravity along -y) with both masses scaled."""
    m1, m2 = M1 * mass_scale, M2 * mass_scale
    c1, c12 = math.cos(q[0]), math.cos(q[0] + q[1])
    return G_Y * np.array([(m1 * LC1 + m2 * L1) * c1 + m2 * LC2 * c12, m2 * LC2 * c12])


def load(controller_model: dict[str, Any] | None, tmp_path: Path, **overrides: Any) -> Scenario:
    """The paper scenario with a ``controller_model`` section, written to ``tmp_path``."""
    data = scenario_dict("two_link_paper")
    if controller_model is not None:
        data["controller_model"] = controller_model
    apply_overrides(data, {k.replace("__", "."): v for k, v in overrides.items()})
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return load_scenario(path)


QS = [np.array([0.3, -0.7]), np.array([1.0471975511965976, -1.0471975511965976]), np.zeros(2)]


# --------------------------------------------------------------------------------------------------
# No mismatch: the truth's own objects, the same run bit for bit
# --------------------------------------------------------------------------------------------------


def test_no_mismatch_gives_the_controller_the_true_objects(paper_scenario: Scenario) -> None:
    sc = paper_scenario
    assert sc.controller_robot is sc.robot
    assert sc.controller_camera is sc.camera
    assert sc.controller_features is sc.point_features
    assert sc.controller_environment is sc.environment
    context = controller_context(sc)
    assert context.robot is sc.robot
    assert context.features is sc.point_features
    assert context.environment is sc.environment
    assert sc.config.controller_model.summary() == {}


def test_defaults_written_out_are_no_mismatch_bit_for_bit(tmp_path: Path) -> None:
    defaults = {
        "robot": {"link_mass_scale": 1.0, "link_inertia_scale": 1},
        "environment": {"plane_offset_m": 0.0, "stiffness_scale": 1.0},
        "camera": {"focal_length_scale": 1.0, "principal_point_offset_px": [0, 0]},
    }
    explicit = load(defaults, tmp_path)
    assert explicit.controller_robot is explicit.robot
    assert explicit.controller_features is explicit.point_features
    assert explicit.controller_environment is explicit.environment
    reference = load_scenario(SCENARIO_DIR / "two_link_paper.yaml")
    log_a = simulate(reference, "proposed", duration_s=0.3)
    log_b = simulate(explicit, "proposed", duration_s=0.3)
    for name in ("q", "dq", "tau_cmd_Nm", "force_world_N", "features_px", "true_features_px"):
        np.testing.assert_array_equal(getattr(log_a, name), getattr(log_b, name), err_msg=name)
    assert compute_metrics(log_b, explicit)["model_mismatch"] == {}


# --------------------------------------------------------------------------------------------------
# The robot
# --------------------------------------------------------------------------------------------------


def test_link_scales_scale_the_controllers_dynamics_only(tmp_path: Path) -> None:
    sc = load({"robot": {"link_mass_scale": 1.1, "link_inertia_scale": 1.1}}, tmp_path)
    assert sc.controller_robot is not sc.robot
    for q in QS:
        np.testing.assert_allclose(sc.controller_robot.mass_matrix(q), two_link_mass_matrix(q, 1.1))
        np.testing.assert_allclose(sc.controller_robot.gravity_torque(q), two_link_gravity(q, 1.1))
        # the truth (and a fresh plant copy) keep Eq. 29's masses
        np.testing.assert_allclose(sc.robot.mass_matrix(q), two_link_mass_matrix(q))
        np.testing.assert_allclose(sc.build_robot().gravity_torque(q), two_link_gravity(q))
        # the kinematics are the truth's
        np.testing.assert_array_equal(sc.controller_robot.ee_position(q), sc.robot.ee_position(q))
    assert sc.controller_features.robot is sc.controller_robot
    assert sc.controller_camera is sc.camera
    assert sc.controller_environment is sc.environment
    assert controller_context(sc).robot is sc.controller_robot
    assert sc.config.controller_model.summary() == {
        "robot": {"link_mass_scale": 1.1, "link_inertia_scale": 1.1}
    }


def test_inertia_scale_scales_the_rotational_inertias_and_keeps_the_masses(
    ur5: RobotModel,
) -> None:
    scaled = scaled_link_inertias(ur5, 1.0, 2.5)
    for i in range(1, ur5.model.njoints):
        true, model = ur5.model.inertias[i], scaled.model.inertias[i]
        assert model.mass == true.mass
        np.testing.assert_array_equal(model.lever, true.lever)
        np.testing.assert_allclose(model.inertia, 2.5 * np.asarray(true.inertia))
    # M is linear in the rotational inertias: M(2.5) - M(1) = 1.5 (M(2) - M(1)).
    q = np.array([0.1, -1.2, 1.4, -0.4, 1.3, 0.2])
    doubled = scaled_link_inertias(ur5, 1.0, 2.0)
    np.testing.assert_allclose(
        scaled.mass_matrix(q) - ur5.mass_matrix(q),
        1.5 * (doubled.mass_matrix(q) - ur5.mass_matrix(q)),
        atol=1e-12,
    )
    assert not np.allclose(scaled.mass_matrix(q), ur5.mass_matrix(q))
    np.testing.assert_allclose(scaled.gravity_torque(q), ur5.gravity_torque(q), atol=1e-12)
    # both equal: the whole spatial inertia, hence M, scales
    both = scaled_link_inertias(ur5, 0.9, 0.9)
    np.testing.assert_allclose(both.mass_matrix(q), 0.9 * ur5.mass_matrix(q), atol=1e-12)
    assert scaled.limits is ur5.limits


def heavier_urdf(folder: Path, name: str = "heavy.urdf", joint2: str = "joint2") -> Path:
    """The two-link URDF with m1 = 1.65 kg, m2 = 1.1 kg (x 1.1), effort 5 N m, joint 2 named."""
    text = TWO_LINK_URDF.read_text(encoding="utf-8")
    text = text.replace('<mass value="1.5"/>', '<mass value="1.65"/>')
    text = text.replace('<mass value="1.0"/>', '<mass value="1.1"/>')
    text = text.replace('effort="20"', 'effort="5"').replace('"joint2"', f'"{joint2}"')
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path


def test_another_urdf_is_the_controllers_robot_with_the_true_limits(tmp_path: Path) -> None:
    heavier_urdf(tmp_path)
    sc = load({"robot": {"urdf": "heavy.urdf"}}, tmp_path)  # relative to the scenario file
    assert sc.controller_robot.urdf_path == (tmp_path / "heavy.urdf").resolve()
    for q in QS:
        np.testing.assert_allclose(sc.controller_robot.mass_matrix(q), two_link_mass_matrix(q, 1.1))
        np.testing.assert_allclose(sc.robot.mass_matrix(q), two_link_mass_matrix(q))
    context = controller_context(sc)
    np.testing.assert_array_equal(context.torque_limit_Nm, [20.0, 20.0])  # not the URDF's 5
    # the run folder's copy names the URDF absolutely and loads back to the same model
    data = yaml.safe_load(sc.to_yaml())
    assert data["controller_model"]["robot"]["urdf"] == str((tmp_path / "heavy.urdf").resolve())
    again = scenario_from_mapping(data, SCENARIO_DIR / "elsewhere.yaml")
    np.testing.assert_allclose(
        again.controller_robot.mass_matrix(QS[0]), two_link_mass_matrix(QS[0], 1.1)
    )


def test_a_urdf_with_other_joints_is_refused(tmp_path: Path) -> None:
    heavier_urdf(tmp_path, joint2="elbow")
    with pytest.raises(ConfigError, match=r"the joints \['joint1', 'elbow'\].*same robot") as info:
        load({"robot": {"urdf": "heavy.urdf"}}, tmp_path)
    assert info.value.key == "controller_model.robot.urdf"


def test_ipopt_refuses_a_robot_with_scaled_links(tmp_path: Path) -> None:
    sc = load({"robot": {"link_mass_scale": 0.9}}, tmp_path)
    with pytest.raises(ControllerError, match="solver 'ipopt' rebuilds the robot from its URDF"):
        build_controller(sc, "proposed", {"solver": "ipopt"})


def test_the_casadi_linearisation_refuses_a_robot_with_scaled_links(tmp_path: Path) -> None:
    # adam rebuilds the robot from the URDF: it would silently drop the controller's masses.
    sc = load({"robot": {"link_mass_scale": 1.1}}, tmp_path)
    with pytest.raises(ControllerError, match=r"sqp\.linearisation 'casadi' rebuilds the robot"):
        build_controller(sc, "proposed", {"sqp": {"linearisation": "casadi"}})
    build_controller(load(None, tmp_path), "proposed", {"sqp": {"linearisation": "casadi"}})


# --------------------------------------------------------------------------------------------------
# The camera
# --------------------------------------------------------------------------------------------------


def test_camera_intrinsics_errors_change_only_the_controllers_camera(tmp_path: Path) -> None:
    sc = load(
        {"camera": {"focal_length_scale": 1.05, "principal_point_offset_px": [10.0, -4.0]}},
        tmp_path,
    )
    true, model = sc.camera.intrinsics, sc.controller_camera.intrinsics
    assert (true.fx_px, true.fy_px, true.cx_px, true.cy_px) == (1000.0, 1000.0, 0.0, 0.0)
    assert (model.fx_px, model.fy_px) == pytest.approx((1050.0, 1050.0), rel=1e-15)
    assert (model.cx_px, model.cy_px) == (10.0, -4.0)
    assert (model.width_px, model.height_px) == (1280, 720)
    # Eq. 2 by hand: the camera at (0, 0, -2) m looks along +z; u = f x / z + c.
    q = QS[1]
    x, y, _ = sc.robot.ee_position(q)
    expected = np.array([1050.0 * x / 2.0 + 10.0, 1050.0 * y / 2.0 - 4.0])
    np.testing.assert_allclose(sc.controller_features.features(q), expected, rtol=1e-12)
    np.testing.assert_allclose(sc.point_features.features(q), [500.0 * x, 500.0 * y], rtol=1e-12)
    assert sc.controller_features.robot is sc.robot
    assert controller_context(sc).features is sc.controller_features
    # s_d stays the true camera's image of the path
    reference = load_scenario(SCENARIO_DIR / "two_link_paper.yaml")
    for t in (0.0, 2.0, 4.5):
        np.testing.assert_array_equal(sc.desired_features(t), reference.desired_features(t))


def test_camera_pose_errors_move_and_turn_the_controllers_camera(tmp_path: Path) -> None:
    roll = 0.0175
    sc = load(
        {"camera": {"position_offset_m": [0.01, 0.0, 0.0], "rpy_offset_rad": [roll, 0.0, 0.0]}},
        tmp_path,
    )
    t_wc = sc.controller_camera.transform_camera_to_world()
    np.testing.assert_allclose(t_wc[:3, 3], [0.01, 0.0, -2.0])
    c, s = math.cos(roll), math.sin(roll)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])  # the true rotation is I
    np.testing.assert_allclose(t_wc[:3, :3], rx, atol=1e-15)
    np.testing.assert_array_equal(sc.camera.transform_camera_to_world(), _pose((0, 0, -2.0)))
    # Eq. 2 by hand in the moved camera: p_c = R^T (p_w - t).
    q = QS[0]
    p_c = rx.T @ (sc.robot.ee_position(q) - t_wc[:3, 3])
    expected = 1000.0 * p_c[:2] / p_c[2]
    np.testing.assert_allclose(sc.controller_features.features(q), expected, rtol=1e-12)


def _pose(position: tuple[float, float, float]) -> np.ndarray:
    out = np.eye(4)
    out[:3, 3] = position
    return out


def test_the_camera_sensor_and_the_metrics_keep_the_true_camera(tmp_path: Path) -> None:
    sc = load({"camera": {"focal_length_scale": 1.05}}, tmp_path)
    log = simulate(sc, "ibvs", duration_s=0.05)
    np.testing.assert_allclose(log.features_px[0], sc.point_features.features(sc.initial_q))
    frames = [0, 20, 40]  # the camera's frames at 50 Hz (held in between), no pixel noise
    np.testing.assert_allclose(log.features_px[frames], log.true_features_px[frames], rtol=1e-12)
    assert not np.allclose(log.features_px[0], sc.controller_features.features(sc.initial_q))
    metrics = compute_metrics(log, sc)
    assert metrics["model_mismatch"] == {"camera": {"focal_length_scale": 1.05}}


def test_eye_in_hand_offsets_are_in_the_mount_frame() -> None:
    sc = load_scenario(SCENARIO_DIR / "panda_eye_in_hand.yaml")
    roll_pitch_yaw = (0.01, -0.02, 0.03)
    camera = offset_camera(
        sc.camera, position_offset_m=(0.0, 0.005, 0.0), rpy_offset_rad=roll_pitch_yaw
    )
    true = sc.camera.transform_camera_to_frame
    model = camera.transform_camera_to_frame
    assert true is not None and model is not None
    np.testing.assert_allclose(model[:3, 3], true[:3, 3] + [0.0, 0.005, 0.0])
    np.testing.assert_allclose(model[:3, :3], true[:3, :3] @ pin.rpy.rpyToMatrix(*roll_pitch_yaw))
    assert camera.mount_frame == sc.camera.mount_frame
    assert camera.intrinsics == sc.camera.intrinsics


# --------------------------------------------------------------------------------------------------
# The environment
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("offset_m", [0.005, -0.005])
def test_plane_offset_moves_the_modelled_wall_along_its_normal(
    tmp_path: Path, offset_m: float
) -> None:
    sc = load({"environment": {"plane_offset_m": offset_m, "stiffness_scale": 3.0}}, tmp_path)
    true, model = sc.environment.planes[0], sc.controller_environment.planes[0]
    # the wall x = 1.5 m faces -x: a positive offset moves it toward free space, x < 1.5 m
    np.testing.assert_allclose(model.point_world, [1.5 - offset_m, 0.0, 0.0])
    np.testing.assert_array_equal(model.normal_world, [-1.0, 0.0, 0.0])
    assert model.stiffness_N_per_m == 30000.0
    assert model.damping_Ns_per_m == true.damping_Ns_per_m == 0.57
    np.testing.assert_array_equal(true.point_world, [1.5, 0.0, 0.0])
    assert true.stiffness_N_per_m == 10000.0
    # a tool at x = 1.498 m: 2 mm from the true wall, 2 mm - offset from the modelled one
    tool = np.array([1.498, 0.4, 0.0])
    assert model.penetration_m(tool) == pytest.approx(true.penetration_m(tool) + offset_m)
    assert controller_context(sc).environment is sc.controller_environment
    assert sc.controller_robot is sc.robot and sc.controller_features is sc.point_features


def test_plane_normal_tilt_is_a_world_rotation_vector_about_the_moved_point() -> None:
    wall = Environment((ContactPlane((1.5, 0.0, 0.0), (-1.0, 0.0, 0.0), 1e4, 0.5),))
    angle = 0.02
    model = offset_environment(wall, plane_offset_m=0.01, plane_normal_tilt_rad=(0.0, 0.0, angle))
    plane = model.planes[0]
    np.testing.assert_allclose(plane.normal_world, [-math.cos(angle), -math.sin(angle), 0.0])
    np.testing.assert_allclose(plane.point_world, [1.49, 0.0, 0.0])
    np.testing.assert_array_equal(wall.planes[0].normal_world, [-1.0, 0.0, 0.0])


def test_the_plant_keeps_the_true_wall(tmp_path: Path) -> None:
    """5 mm into the true wall (x = 1.5 m, 1e4 N/m) the plant's force is 50 N whatever the
    controller's model of the wall (10 mm closer, 0.3 times as stiff)."""
    from vampc.sim.plant import PinocchioPlant

    sc = load({"environment": {"plane_offset_m": 0.01, "stiffness_scale": 0.3}}, tmp_path)
    plant = PinocchioPlant(sc.build_robot(), sc.environment)
    # the tool at (1.505, 0.4) m, elbow down (inverse kinematics of Eq. 29's arm)
    x, y, l2 = 1.505, 0.4, 0.8
    q2 = -math.acos((x * x + y * y - L1**2 - l2**2) / (2 * L1 * l2))
    q1 = math.atan2(y, x) - math.atan2(l2 * math.sin(q2), L1 + l2 * math.cos(q2))
    state = plant.reset(np.array([q1, q2]), np.zeros(2))
    np.testing.assert_allclose(state.tool_position_world_m, [x, y, 0.0], atol=1e-12)
    np.testing.assert_allclose(state.contact_force_world_N, [50.0, 0.0, 0.0], atol=1e-8)
    model_force = sc.controller_environment.normal_forces_N(
        state.tool_position_world_m, np.zeros(3)
    )
    assert model_force[0] == pytest.approx(0.3e4 * 0.015)


# --------------------------------------------------------------------------------------------------
# Every controller gets the controller's models
# --------------------------------------------------------------------------------------------------


def test_every_controller_gets_the_mismatched_context(tmp_path: Path) -> None:
    sc = load(
        {
            "robot": {"link_mass_scale": 0.9},
            "camera": {"focal_length_scale": 0.95},
            "environment": {"plane_offset_m": 0.005},
        },
        tmp_path,
    )
    for name in controller_names():
        context = build_controller(sc, name).context
        assert context.robot is sc.controller_robot, name
        assert context.features is sc.controller_features, name
        assert context.environment is sc.controller_environment, name


def test_a_mass_mismatch_changes_the_command_not_the_plant(tmp_path: Path) -> None:
    """IBVS commands tau = M(q) ddq + C dq + G(q) with its model (Eq. 1); ddq comes from the
    image only. The two-link's links are point masses, so M and G of the 0.9 model are 0.9 times
    the truth's, and so is the first command; the plant starts from the same state."""
    nominal = load(None, tmp_path)
    light = load({"robot": {"link_mass_scale": 0.9}}, tmp_path)
    log_a = simulate(nominal, "ibvs", duration_s=0.002)
    log_b = simulate(light, "ibvs", duration_s=0.002)
    np.testing.assert_array_equal(log_a.q[0], log_b.q[0])
    np.testing.assert_array_equal(log_a.features_px[0], log_b.features_px[0])
    assert np.abs(log_a.tau_cmd_Nm[0]).min() > 1.0
    np.testing.assert_allclose(log_b.tau_cmd_Nm[0], 0.9 * log_a.tau_cmd_Nm[0], rtol=1e-9)


# --------------------------------------------------------------------------------------------------
# Metrics and sweep columns
# --------------------------------------------------------------------------------------------------


def test_the_mismatch_summary_lists_the_non_default_keys() -> None:
    config = ControllerModelConfig(
        camera={"principal_point_offset_px": (10.0, 10.0)},  # type: ignore[arg-type]
        environment={"stiffness_scale": 0.3},  # type: ignore[arg-type]
    )
    summary = config.summary()
    assert summary == {
        "environment": {"stiffness_scale": 0.3},
        "camera": {"principal_point_offset_px": [10.0, 10.0]},
    }
    row = flatten_metrics({"model_mismatch": summary, "scenario": "x"})
    assert row == {
        "model_mismatch": "camera.principal_point_offset_px=[10.0, 10.0]; "
        "environment.stiffness_scale=0.3"
    }
    assert flatten_metrics({"model_mismatch": {}}) == {"model_mismatch": "none"}
    assert not is_metric_column("model_mismatch")  # a label: no rule compares it


# --------------------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("section", "key", "match"),
    [
        (
            {"robot": {"link_mass_scale": 0.0}},
            "robot.link_mass_scale",
            "must be a finite number > 0",
        ),
        ({"robot": {"link_mass_scale": -1.1}}, "robot.link_mass_scale", "> 0"),
        ({"robot": {"link_inertia_scale": 0}}, "robot.link_inertia_scale", "> 0"),
        ({"robot": {"link_mass_scale": math.nan}}, "robot.link_mass_scale", "finite"),
        ({"robot": {"masses": 1.0}}, "robot.masses", "unknown key 'masses'; expected one of: urdf"),
        ({"robot": {"urdf": "missing.urdf"}}, "robot.urdf", "URDF file not found"),
        ({"environment": {"stiffness_scale": 0.0}}, "environment.stiffness_scale", "> 0"),
        ({"environment": {"plane_offset_m": math.inf}}, "environment.plane_offset_m", "finite"),
        (
            {"environment": {"plane_normal_tilt_rad": [0.0, 0.0, 1.6]}},
            "environment.plane_normal_tilt_rad",
            "below pi/2",
        ),
        ({"camera": {"focal_length_scale": -0.95}}, "camera.focal_length_scale", "> 0"),
        (
            {"camera": {"principal_point_offset_px": [10]}},
            "camera.principal_point_offset_px",
            "too few",
        ),
        ({"camera": {"rpy_offset_rad": [0, 0]}}, "camera.rpy_offset_rad", "too few"),
        ({"camera": {"position_offset_m": [0.0, 0.0, 2.5]}}, "camera", "behind the camera"),
        ({"camera": {"fx_px": 1000.0}}, "camera.fx_px", "unknown key 'fx_px'"),
        ({"bias_N": [0.1, 0, 0]}, "bias_N", "unknown key 'bias_N'"),
    ],
)
def test_bad_values_are_refused_naming_the_key(
    tmp_path: Path, section: dict[str, Any], key: str, match: str
) -> None:
    data = scenario_dict("two_link_paper")
    data["controller_model"] = section
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    with pytest.raises(ConfigError, match=match) as info:
        load_scenario(path)
    assert info.value.key == f"controller_model.{key}"
    assert str(info.value).startswith(f"{path}: key 'controller_model.{key}'")


def test_the_cli_exits_2_with_one_line_on_a_bad_key(tmp_path: Path) -> None:
    data = scenario_dict("two_link_paper")
    data["controller_model"] = {"robot": {"link_mass_scale": 0.0}}
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    command = [sys.executable, "-m", "vampc.cli", "run", str(path), "--out", str(tmp_path / "o")]
    result = subprocess.run(command, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert "key 'controller_model.robot.link_mass_scale'" in lines[0]
    assert str(path) in lines[0]
    assert not (tmp_path / "o").exists()
