"""Tests of vampc.scenario.load: the shipped scenarios, the paper's numbers, s_d, bad inputs."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from vampc.errors import ConfigError
from vampc.scenario.load import (
    Scenario,
    default_scenario_path,
    load_scenario,
    shipped_scenarios,
)

REPO_ROOT = Path(__file__).resolve().parents[1]
TWO_LINK_URDF = REPO_ROOT / "robots" / "two_link" / "two_link.urdf"
TIMES_S = (0.0, 0.5, 1.2, 1.5, 2.0, 3.3, 4.75, 5.0)


def expect_load_error(path: Path, key: str | None, match: str) -> ConfigError:
    """load_scenario(path) raises a ConfigError naming ``path`` and the dotted ``key``."""
    with pytest.raises(ConfigError, match=match) as info:
        load_scenario(path)
    err = info.value
    assert err.file is not None
    assert err.file.resolve() == path.resolve()
    assert str(err).startswith(str(err.file) + ": ")
    assert err.key == key
    if key is not None:
        assert f"key '{key}'" in str(err)
    return err


# --------------------------------------------------------------------------------------------------
# Shipped scenarios
# --------------------------------------------------------------------------------------------------


def test_shipped_scenarios_are_listed() -> None:
    names = [p.stem for p in shipped_scenarios()]
    assert "two_link_paper" in names
    assert "ur5_table" in names
    assert names == sorted(names)
    assert default_scenario_path().name == "two_link_paper.yaml"
    assert load_scenario().name == "two_link_paper"


@pytest.mark.parametrize(
    ("fixture", "name", "n", "k"),
    [("paper_scenario", "two_link_paper", 2, 1), ("ur5_scenario", "ur5_table", 6, 4)],
)
def test_shipped_scenario_parts(
    request: pytest.FixtureRequest, fixture: str, name: str, n: int, k: int
) -> None:
    scenario: Scenario = request.getfixturevalue(fixture)
    assert scenario.name == name
    assert scenario.path is not None and scenario.path.is_absolute()
    assert scenario.robot.n == n
    assert scenario.initial_q.shape == (n,)
    assert scenario.initial_dq.shape == (n,)
    assert scenario.acceleration_limit_rad_s2.shape == (n,)
    np.testing.assert_array_equal(scenario.acceleration_limit_rad_s2, np.full(n, 5.0))
    s0 = scenario.features(scenario.initial_q)
    assert s0.shape == (2 * k,)
    assert s0.dtype == np.float64
    jac = scenario.feature_jacobian(scenario.initial_q)
    assert jac.shape == (2 * k, n)
    assert scenario.image_lower_px.shape == (2 * k,)
    assert scenario.image_upper_px.shape == (2 * k,)
    assert np.all(s0 > scenario.image_lower_px)
    assert np.all(s0 < scenario.image_upper_px)
    assert scenario.desired_features(0.0).shape == (2 * k,)
    assert len(scenario.environment.planes) == 1


@pytest.mark.parametrize("fixture", ["paper_scenario", "ur5_scenario"])
def test_feature_jacobian_is_the_derivative_of_the_features(
    request: pytest.FixtureRequest, fixture: str
) -> None:
    scenario: Scenario = request.getfixturevalue(fixture)
    q = scenario.initial_q + 0.05
    h = 1e-6
    fd = np.column_stack(
        [
            (scenario.features(q + h * e) - scenario.features(q - h * e)) / (2 * h)
            for e in np.eye(q.size)
        ]
    )
    np.testing.assert_allclose(scenario.feature_jacobian(q), fd, rtol=1e-6, atol=1e-4)


def test_paper_numbers(paper_scenario: Scenario) -> None:
    s = paper_scenario
    # Table 1: q(0) = (pi/3, -pi/3), tip at (1.3, 0.866) m
    np.testing.assert_allclose(s.initial_q, [np.pi / 3, -np.pi / 3], rtol=0, atol=1e-15)
    np.testing.assert_allclose(s.robot.ee_position(s.initial_q), [1.3, 0.8660254, 0.0], atol=1e-7)
    # Section 5.1: start features (650, 433.0) px
    np.testing.assert_allclose(s.features(s.initial_q), [650.0, 433.0127], atol=1e-4)
    # s_d during the approach: P1 = (1.5, 0.4) m seen at (750, 200) px
    for t in (0.0, 0.4, 1.0, 1.499):
        assert s.path_reference.phase_name(t) == "approach"
        np.testing.assert_allclose(s.desired_features(t), [750.0, 200.0], atol=1e-9)
    # Eq. 31: y = 0.4 + 0.01 (t - 1.5) m, so y(5 s) = 0.435 m
    np.testing.assert_allclose(s.path_reference.position(5.0), [1.5, 0.435, 0.0], atol=1e-12)
    np.testing.assert_allclose(s.path_reference.position(3.25), [1.5, 0.4175, 0.0], atol=1e-12)
    np.testing.assert_allclose(s.desired_features(5.0), [750.0, 217.5], atol=1e-9)
    assert s.path_reference.phase_name(3.0) == "interaction"
    # the wall at x = 1.5 m and the 10 N command from 2 s to 4 s
    assert s.force_command.magnitude_N(1.9) == 0.0
    assert s.force_command.magnitude_N(3.0) == pytest.approx(10.0)
    # Eq. 30
    np.testing.assert_array_equal(s.robot.limits.torque_limit_Nm, [20.0, 20.0])
    np.testing.assert_array_equal(s.image_lower_px, [0.0, 0.0])
    np.testing.assert_array_equal(s.image_upper_px, [1280.0, 720.0])


@pytest.mark.parametrize("fixture", ["paper_scenario", "ur5_scenario"])
def test_desired_features_fast_path_matches_the_general_projection(
    request: pytest.FixtureRequest, fixture: str
) -> None:
    scenario: Scenario = request.getfixturevalue(fixture)
    assert scenario._desired_fast is not None  # eye-to-hand: the fast path is used
    for t in TIMES_S:
        general = scenario.point_features.desired(scenario.path_reference.pose(t))
        np.testing.assert_allclose(scenario.desired_features(t), general, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("name", ["two_link_paper", "ur5_table", "panda_eye_in_hand"])
def test_desired_features_at_times_is_desired_features_per_time_bit_for_bit(name: str) -> None:
    scenario = load_scenario(name)
    # The Panda's camera is eye-in-hand: the per-time fallback.
    assert (scenario._desired_fast is None) == (name == "panda_eye_in_hand")
    end = scenario.path_reference.end_s
    rng = np.random.default_rng(2)
    grid = (np.arange(-0.1, end + 0.3, 0.0173) + 0.02 * np.arange(1, 7)[:, None]).T.tolist()
    for times in [*grid, rng.uniform(-0.5, end + 0.5, 40).tolist(), [1.5], []]:
        batched = scenario.desired_features_at_times(times)
        assert batched.shape == (len(times), scenario.point_features.dim)
        single = np.array([scenario.desired_features(t) for t in times])
        assert batched.tobytes() == single.reshape(batched.shape).tobytes()


def test_ur5_desired_features_are_the_tool_at_the_desired_pose(ur5_scenario: Scenario) -> None:
    """With the initial orientation, s_d(0) is what the camera sees with the tool at P1."""
    s = ur5_scenario
    pose = s.path_reference.pose(0.0)
    rotation0, _ = s.robot.frame_placement(s.initial_q, s.robot.ee_frame)
    np.testing.assert_allclose(pose[:3, :3], rotation0, atol=1e-12)
    np.testing.assert_allclose(pose[:3, 3], [0.45, 0.15, 0.30], atol=1e-12)
    points_world = s.point_features.points @ rotation0.T + pose[:3, 3]
    pixels, depths = s.camera.project(points_world)
    assert np.all(depths > 0)
    np.testing.assert_allclose(s.desired_features(0.0), pixels.reshape(-1), atol=1e-9)


def _rotation(axis: int, angle: float) -> np.ndarray:
    """Elementary rotation about world axis 0, 1 or 2 (x, y, z)."""
    c, s = np.cos(angle), np.sin(angle)
    i, j = [k for k in range(3) if k != axis]
    out = np.eye(3)
    out[i, i], out[i, j], out[j, i], out[j, j] = c, -s, s, c
    return out if axis != 1 else out.T  # Ry: [[c, 0, s], [0, 1, 0], [-s, 0, c]]


def test_rpy_is_the_urdf_convention(ur5_scenario: Scenario, write_scenario) -> None:
    """rpy_rad (camera, trajectory) is URDF roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    roll = -2.214297435588181  # ur5_table.yaml: the camera looks 37 deg downwards
    np.testing.assert_allclose(
        ur5_scenario.camera.transform_camera_to_world()[:3, :3], _rotation(0, roll), atol=1e-15
    )
    rpy = (0.3, -0.2, 1.1)
    scenario = load_scenario(write_scenario({"trajectory.rpy_rad": list(rpy)}))
    expected = _rotation(2, rpy[2]) @ _rotation(1, rpy[1]) @ _rotation(0, rpy[0])
    rotation = scenario.path_reference.rotation_frame_to_world
    np.testing.assert_allclose(rotation, expected, atol=1e-15)


def test_relative_urdf_path_is_relative_to_the_scenario_file(
    write_scenario, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    folder = tmp_path / "deep" / "folder"
    folder.mkdir(parents=True)
    relative = os.path.relpath(TWO_LINK_URDF, folder)
    path = write_scenario({"robot.urdf": relative}, name="deep/folder/relative.yaml")
    monkeypatch.chdir(tmp_path)  # not the scenario's folder
    scenario = load_scenario(path)
    assert scenario.robot.n == 2


@pytest.mark.parametrize("fixture", ["paper_scenario", "ur5_scenario"])
def test_to_yaml_round_trips(request: pytest.FixtureRequest, fixture: str, tmp_path: Path) -> None:
    scenario: Scenario = request.getfixturevalue(fixture)
    copy_path = tmp_path / "elsewhere" / "scenario.yaml"
    copy_path.parent.mkdir()
    copy_path.write_text(scenario.to_yaml(), encoding="utf-8")
    again = load_scenario(copy_path)
    if scenario.config.robot.urdf is not None:
        assert Path(str(again.config.robot.urdf)).is_absolute()
        assert again.config.robot.urdf == str(TWO_LINK_URDF.resolve())
    data_a = yaml.safe_load(scenario.to_yaml())
    data_b = yaml.safe_load(again.to_yaml())
    assert data_a == data_b
    np.testing.assert_array_equal(again.initial_q, scenario.initial_q)
    np.testing.assert_array_equal(again.desired_features(2.5), scenario.desired_features(2.5))


# --------------------------------------------------------------------------------------------------
# Bad inputs: ConfigError naming the file and the key
# --------------------------------------------------------------------------------------------------


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nowhere.yaml"
    expect_load_error(path, None, r"scenario file not found")


def test_a_missing_path_is_not_taken_for_a_shipped_name(tmp_path: Path) -> None:
    # Only a bare name (no folder) is looked up among the shipped scenarios.
    expect_load_error(
        tmp_path / "two_link_paper",
        None,
        r"scenario file not found, nor a shipped scenario name "
        r"\(shipped: panda_7dof_eye_in_hand, panda_eye_in_hand, two_link_paper, ",
    )


def test_load_a_shipped_scenario_by_name() -> None:
    scenario = load_scenario("ur5_table")
    assert scenario.name == "ur5_table"
    assert scenario.path == (REPO_ROOT / "scenarios" / "ur5_table.yaml").resolve()


@pytest.mark.parametrize(
    ("text", "where"),
    [
        ("robot: [1, 2\ncamera: {\n", "line 2, column 7"),
        ("a: b: c\n", "line 1, column 5"),
        ("robot:\n\turdf: x\n", "line 2, column 1"),
    ],
)
def test_yaml_that_does_not_parse(write_scenario, text: str, where: str) -> None:
    path = write_scenario(text=text, name="broken.yaml")
    expect_load_error(path, None, rf"YAML does not parse at {where}")


def test_file_that_is_not_utf8(tmp_path: Path) -> None:
    path = tmp_path / "binary.yaml"
    path.write_bytes(b"\xff\xfe\x00 not text")
    expect_load_error(path, None, r"cannot read the file")


def test_missing_urdf(write_scenario, tmp_path: Path) -> None:
    path = write_scenario({"robot.urdf": "robots/none.urdf"})
    err = expect_load_error(path, "robot.urdf", r"URDF file not found")
    assert str(tmp_path / "robots" / "none.urdf") in str(err)


@pytest.mark.parametrize(
    "urdf_text",
    ['<robot name="x"><link name=', "not xml at all"],
    ids=["truncated", "not-xml"],
)
def test_urdf_that_does_not_parse(write_scenario, tmp_path: Path, urdf_text: str) -> None:
    (tmp_path / "bad.urdf").write_text(urdf_text, encoding="utf-8")
    path = write_scenario({"robot.urdf": "bad.urdf"})
    err = expect_load_error(path, "robot.urdf", r"bad\.urdf: the URDF is not well-formed XML")
    assert "fix the file" in str(err)


def test_unknown_ee_frame(write_scenario) -> None:
    path = write_scenario({"robot.ee_frame": "gripper"})
    with pytest.raises(ConfigError, match=r"unknown end-effector frame 'gripper'") as info:
        load_scenario(path)
    err = info.value
    assert err.file == path.resolve()
    assert err.key == "robot.ee_frame"
    assert "tool" in str(err)  # lists the available frames


def test_urdf_needs_an_ee_frame(write_scenario) -> None:
    path = write_scenario({"robot.ee_frame": "<delete>"})
    expect_load_error(path, "robot.ee_frame", r"required with 'urdf'")


@pytest.mark.parametrize(
    ("overrides", "key", "match"),
    [
        (
            {"initial_state.q_rad": [0.1, 0.2, 0.3]},
            "initial_state.q_rad",
            r"2 (joint pos\w*|numbers), got 3",
        ),
        ({"initial_state.q_rad": [0.1]}, "initial_state.q_rad", r"expected 2 joint positions"),
        ({"initial_state.dq_rad_s": [0.1]}, "initial_state.dq_rad_s", r"expected 2 joint vel"),
        ({"initial_state.dq_rad_s": [0, 0, 0]}, "initial_state.dq_rad_s", r"expected 2 joint vel"),
    ],
)
def test_wrong_initial_state_length(
    write_scenario, overrides: dict[str, Any], key: str, match: str
) -> None:
    expect_load_error(write_scenario(overrides), key, match)


def test_ur5_initial_state_length(write_scenario) -> None:
    path = write_scenario({"initial_state.q_rad": [0.0, -1.57]}, base="ur5_table")
    expect_load_error(path, "initial_state.q_rad", r"6 (joint positions|numbers), got 2")


def test_feature_outside_the_image_at_the_start(write_scenario) -> None:
    # q = (-1, 0): the tip is below the camera's v = 0 row
    path = write_scenario({"initial_state.q_rad": [-1.0, 0.0]})
    err = expect_load_error(path, "initial_state.q_rad", r"outside the image bounds")
    assert "feature point 0" in str(err)


def test_feature_outside_custom_image_bounds(write_scenario) -> None:
    path = write_scenario({"camera.image_upper_px": [600.0, 720.0]})  # u0 = 650 > 600
    expect_load_error(path, "initial_state.q_rad", r"outside the image bounds")


def test_unknown_approach_phase(write_scenario) -> None:
    path = write_scenario({"metrics.approach_phase": "reach"})
    expect_load_error(path, "metrics.approach_phase", r"no phase named 'reach'")


@pytest.mark.parametrize(
    ("overrides", "key", "match"),
    [
        ({"features.frame": "gripper"}, "features.frame", r"unknown frame 'gripper'"),
        (
            {"camera.eye_to_hand.position_world_m": [0.0, 0.0, 2.0]},
            "features.points_m",
            r"behind the camera",
        ),
        (
            {"environment.planes.0.normal_world": [0.0, 0.0, 0.0]},
            "environment.planes",
            r"non-zero",
        ),
        (
            {"environment.planes.0.stiffness_N_per_m": -1.0},
            "environment.planes.0.stiffness_N_per_m",
            r"must be >= 0",
        ),
        ({"trajectory.phases.1.start_s": 2.0}, "trajectory.phases", r"gap"),
        ({"force_command.direction_world": [0.0, 0.0, 0.0]}, "force_command", r"non-zero"),
        ({"robot.acceleration_limit_rad_s2": -1.0}, "robot.acceleration_limit_rad_s2", r"> 0"),
        (
            {"robot.torque_limit_Nm": [1.0, 2.0, 3.0]},
            "robot.torque_limit_Nm",
            r"torque_limit_Nm' must be a scalar or have length 2",
        ),
        ({"robot.active_joints": ["elbow"]}, "robot.active_joints", r"unknown joint"),
    ],
)
def test_inconsistent_values(
    write_scenario, overrides: dict[str, Any], key: str, match: str
) -> None:
    expect_load_error(write_scenario(overrides), key, match)


# --------------------------------------------------------------------------------------------------
# Checks at load (issue 9): robot keys, initial state, run size, desired path
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("overrides", "key", "match"),
    [
        ({"robot.ee_frame": "gripper"}, "robot.ee_frame", r"unknown end-effector frame"),
        ({"robot.locked_q_rad": {"joint1": 0.1}}, "robot.locked_q_rad", r"no joint is locked"),
        (
            {"robot.active_joints": ["joint1"], "robot.locked_q_rad": {"joint1": 0.1}},
            "robot.locked_q_rad",
            r"locked_q names an active joint 'joint1'",
        ),
        (
            {"robot.position_upper_rad": -4.0},
            "robot.position_upper_rad",
            r"position_lower_rad must not exceed position_upper_rad",
        ),
    ],
)
def test_robot_errors_name_the_robot_key(
    write_scenario, overrides: dict[str, Any], key: str, match: str
) -> None:
    expect_load_error(write_scenario(overrides), key, match)


def test_a_joint_that_moves_no_inertia_is_refused_at_load(write_scenario, tmp_path: Path) -> None:
    """Joint 2's mass sits on its own axis with no inertia: M(q) is singular (not at the door
    before issue 9: "the state became non-finite")."""
    urdf = tmp_path / "on_axis.urdf"
    text = TWO_LINK_URDF.read_text(encoding="utf-8")
    head, sep, tail = text.partition('<link name="link2">')
    urdf.write_text(head + sep + tail.replace('<origin xyz="0.4 0 0"', '<origin xyz="0 0 0"', 1))
    path = write_scenario({"robot.urdf": str(urdf)})
    err = expect_load_error(path, "robot.urdf", r"mass matrix M\(q\) is singular")
    assert "joint 'joint2'" in str(err)
    assert "<inertial> with mass and inertia about its axis" in str(err)


@pytest.mark.parametrize(
    ("overrides", "key", "match"),
    [
        (
            {"initial_state.q_rad": [1.0471975511965976, -3.5]},
            "initial_state.q_rad",
            r"joint 'joint2' starts at -3.5 rad, outside its position limits \[-3.14159, 3.14159\]"
            r" rad: start inside the limits",
        ),
        (
            {"robot.position_upper_rad": [1.0, 3.0]},  # q1(0) = pi/3 > 1.0
            "initial_state.q_rad",
            r"joint 'joint1' starts at 1.0472 rad, outside its position limits",
        ),
        (
            {"initial_state.dq_rad_s": [0.0, 12.0]},
            "initial_state.dq_rad_s",
            r"joint 'joint2' starts at 12 rad/s, beyond its velocity limit 10 rad/s",
        ),
    ],
)
def test_initial_state_outside_the_joint_limits(
    write_scenario, overrides: dict[str, Any], key: str, match: str
) -> None:
    """Before issue 9 an initial q outside the limits said only "QP infeasible"."""
    expect_load_error(write_scenario(overrides), key, match)


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        ({"simulation.duration_s": 1e12}, "simulation.duration_s"),
        ({"simulation.plant_rate_Hz": 1e12}, "simulation.plant_rate_Hz"),
        # both above the defaults (5 s, 1000 Hz): the one farther above is named
        (
            {"simulation.duration_s": 4000.0, "simulation.plant_rate_Hz": 2000.0},
            "simulation.duration_s",
        ),
        (
            {"simulation.duration_s": 10.0, "simulation.plant_rate_Hz": 1e6},
            "simulation.plant_rate_Hz",
        ),
    ],
)
def test_a_log_over_the_memory_budget_is_refused_before_allocating(
    write_scenario, overrides: dict[str, Any], key: str
) -> None:
    """Before issue 9: a MemoryError (an internal error) or a run that never ends."""
    expect_load_error(
        write_scenario(overrides),
        key,
        r"log rows of 320 bytes, about .* GiB, over the memory budget of 2 GiB \(at most "
        r"6.71e\+06 rows\): shorten simulation.duration_s or lower simulation.plant_rate_Hz",
    )


def test_log_bytes_per_row_covers_the_log(paper_scenario: Scenario, ur5_scenario: Scenario) -> None:
    """The estimate of the budget is what a run's log holds per plant step (and a bit more)."""
    from vampc.scenario.load import log_bytes_per_row
    from vampc.sim.loop import simulate

    for scenario in (paper_scenario, ur5_scenario):
        log = simulate(scenario, "ibvs", duration_s=0.01)
        rows = log.t_s.shape[0]
        held = sum(
            value.nbytes
            for value in vars(log).values()
            if isinstance(value, np.ndarray) and value.shape[:1] == (rows,)
        )
        estimate = log_bytes_per_row(scenario.robot.n, scenario.point_features.dim)
        assert held / rows <= estimate <= held / rows + 8 * 9  # + the tool rotation per step


def test_checked_duration(paper_scenario: Scenario) -> None:
    assert paper_scenario.checked_duration() == 5.0
    assert paper_scenario.checked_duration(0.25) == 0.25
    with pytest.raises(
        ConfigError, match=r"duration \(--duration\) must be a finite number > 0 s, got -1.0"
    ) as info:
        paper_scenario.checked_duration(-1.0)
    assert info.value.key == "simulation.duration_s"
    with pytest.raises(ConfigError, match=r"the duration 1e\+12 s at 1000 Hz .* budget") as info:
        paper_scenario.checked_duration(1e12)
    assert info.value.key == "simulation.duration_s"


@pytest.mark.parametrize(
    ("overrides", "key", "match"),
    [
        pytest.param(
            # a quick move behind the camera, held after the path's end (the run goes on)
            {"trajectory.phases.1.to_m": [1.5, 0.4, -3.0], "trajectory.phases.1.end_s": 1.52},
            "trajectory.phases.1",
            r"the desired path puts feature point 0 behind the camera at t = 1.520 s "
            r"\(desired position \[1.5, 0.4, -3.0\] m\), depth -1 m: keep the path in front",
            id="behind-camera-after-a-move",
        ),
        pytest.param(
            {
                "trajectory.phases.0.from_m": [1.5, 0.4, -3.0],
                "trajectory.phases.1.from_m": [1.5, 0.4, -3.0],
                "trajectory.phases.1.to_m": [1.5, 0.4, -3.0],
            },
            "trajectory.phases.0",
            r"behind the camera at t = 0.000 s .*depth -1 m",
            id="behind-camera-from-the-start",
        ),
        pytest.param(
            {"trajectory.phases.1.to_m": [1.5, -1.5, 0.0]},
            "trajectory.phases.1",
            r"the desired features leave the image at t = \d\.\d+ s .*point 0 of 1 at \(750.0, "
            r"-\d+\.\d\) px, bounds \[0.0, 0.0\] to \[1280.0, 720.0\] px: keep the path in the "
            r"camera's view",
            id="leaves-the-image",
        ),
    ],
)
def test_desired_path_checked_at_load(
    write_scenario, overrides: dict[str, Any], key: str, match: str
) -> None:
    """Before issue 9 a path behind the camera ran to the end, targets at (-1500, -400) px."""
    expect_load_error(write_scenario(overrides), key, match)
