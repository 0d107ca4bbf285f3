"""Tests of vampc.model.urdf: the URDF checks before Pinocchio and the quiet Pinocchio parse."""

from __future__ import annotations

from pathlib import Path

import pytest
from urdf_variants import TWO_LINK_URDF, VARIANTS, write_variant

from vampc.errors import RobotModelError
from vampc.model.robot import RobotModel, example_robot_data_urdf
from vampc.model.urdf import build_model_quietly, resolve_mesh_path, validate_urdf


@pytest.mark.parametrize(
    ("name", "active_joints"),
    [("two_link", None), ("ur5", None), ("panda", [f"panda_joint{i}" for i in range(1, 8)])],
)
def test_shipped_urdfs_pass(name: str, active_joints: list[str] | None) -> None:
    if name == "two_link":
        path, dirs = TWO_LINK_URDF, []
    else:
        path, folders = example_robot_data_urdf(name)
        dirs = list(folders)
    validate_urdf(path, active_joints=active_joints, package_dirs=dirs)
    assert build_model_quietly(path).nq >= 2


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_broken_urdf_is_one_message_naming_the_element(
    name: str, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    path = write_variant(tmp_path, name)
    with pytest.raises(RobotModelError, match=VARIANTS[name].match) as info:
        validate_urdf(path)
    err = info.value
    assert str(err).startswith(f"{path}: ")
    assert "\n" not in str(err)
    assert err.argument == "urdf_path"
    out, printed = capfd.readouterr()
    assert out == printed == ""


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_from_urdf_refuses_broken_urdfs_before_pinocchio(
    name: str, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """RobotModel.from_urdf validates first: nothing reaches urdfdom, nothing is printed."""
    path = write_variant(tmp_path, name)
    with pytest.raises(RobotModelError, match=VARIANTS[name].match):
        RobotModel.from_urdf(path, "tool")
    assert capfd.readouterr() == ("", "")


def test_an_unsupported_joint_named_in_active_joints_blames_active_joints(
    tmp_path: Path,
) -> None:
    path = write_variant(tmp_path, "continuous")
    with pytest.raises(RobotModelError, match=r"joint 'joint2' is 'continuous'") as info:
        validate_urdf(path, active_joints=["joint1", "joint2"])
    assert info.value.argument == "active_joints"


def test_a_locked_unsupported_joint_is_fine(tmp_path: Path) -> None:
    """Only active joints must be 1-DoF: a locked continuous joint is rigid."""
    path = write_variant(tmp_path, "continuous")
    validate_urdf(path, active_joints=["joint1"])
    robot = RobotModel.from_urdf(path, "tool", active_joints=["joint1"])
    assert robot.n == 1


def test_urdfdom_never_prints_and_its_text_becomes_the_error(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """Without the Python checks, Pinocchio's parse of bad XML: urdfdom's fd-2 lines are caught."""
    path = tmp_path / "broken.urdf"
    path.write_text('<robot name="x"><link name=', encoding="utf-8")
    match = r"broken\.urdf: cannot parse URDF: .*\(.*XML"
    with pytest.raises(RobotModelError, match=match) as info:
        build_model_quietly(path)
    assert "\n" not in str(info.value)
    assert "model.cpp" not in str(info.value)  # urdfdom's source locations are dropped
    assert capfd.readouterr() == ("", "")


def test_an_urdfdom_error_fails_even_a_parse_that_returned_a_model(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """urdfdom drops an <inertial> whose mass is not a number, prints an error, returns a model."""
    path = VARIANTS["mass-not-a-number"].write(tmp_path, "mass")
    with pytest.raises(RobotModelError, match=r"urdfdom reported: Inertial: mass \[abc\]"):
        build_model_quietly(path)
    assert capfd.readouterr() == ("", "")


def test_resolve_mesh_path(tmp_path: Path) -> None:
    urdf = tmp_path / "robot" / "urdf" / "r.urdf"
    mesh = tmp_path / "share" / "pkg" / "meshes" / "a.stl"
    mesh.parent.mkdir(parents=True)
    mesh.write_text("solid a\nendsolid a\n")
    urdf.parent.mkdir(parents=True)
    share = tmp_path / "share"
    assert resolve_mesh_path("package://pkg/meshes/a.stl", urdf, [share]) == mesh
    assert resolve_mesh_path(f"file://{mesh}", urdf, []) == mesh
    assert resolve_mesh_path(str(mesh), urdf, []) == mesh
    assert resolve_mesh_path("m.stl", urdf, []) == urdf.parent / "m.stl"
    # package:// also resolves against the URDF's folder and its parents (as the viewer does)
    assert resolve_mesh_path("package://share/pkg/meshes/a.stl", urdf, []) == mesh
