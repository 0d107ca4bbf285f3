"""Shared pytest fixtures."""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from scenario_overrides import apply_overrides

# Before any test module: vampc's QP module loads ProxSuite's portable build, which the first
# import of ProxSuite in a process decides (docs/reliability.md, "Reproducibility").
import vampc.controllers.mpc.qp  # noqa: F401
from vampc.model.robot import RobotModel

REPO_ROOT = Path(__file__).resolve().parents[1]
TWO_LINK_URDF = REPO_ROOT / "robots" / "two_link" / "two_link.urdf"
SCENARIO_DIR = REPO_ROOT / "scenarios"
PAPER_SCENARIO = SCENARIO_DIR / "two_link_paper.yaml"
UR5_SCENARIO = SCENARIO_DIR / "ur5_table.yaml"


@pytest.fixture(scope="session")
def two_link() -> RobotModel:
    """The paper's planar two-link arm, gravity along -y, end effector ``tool``."""
    return RobotModel.from_urdf(TWO_LINK_URDF, "tool", gravity_world=(0.0, -9.81, 0.0))


@pytest.fixture(scope="session")
def ur5() -> RobotModel:
    """The example-robot-data UR5, gravity along -z, end effector ``tool0``."""
    return RobotModel.from_example_robot_data("ur5", gravity_world=(0.0, 0.0, -9.81))


# --------------------------------------------------------------------------------------------------
# Scenarios
# --------------------------------------------------------------------------------------------------


def scenario_dict(name: str = "two_link_paper") -> dict[str, Any]:
    """A shipped scenario as a fresh mapping, its URDF path (if any) made absolute."""
    data = yaml.safe_load((SCENARIO_DIR / f"{name}.yaml").read_text(encoding="utf-8"))
    urdf = data["robot"].get("urdf")
    if urdf is not None:
        data["robot"]["urdf"] = str((SCENARIO_DIR / urdf).resolve())
    return data


@pytest.fixture
def paper_data() -> dict[str, Any]:
    """A fresh mapping of the paper scenario (absolute URDF path), free to modify."""
    return scenario_dict("two_link_paper")


@pytest.fixture(scope="session")
def paper_scenario():
    """The shipped two-link paper scenario (Section 5), loaded once."""
    from vampc.scenario.load import load_scenario

    return load_scenario(PAPER_SCENARIO)


@pytest.fixture(scope="session")
def ur5_scenario():
    """The shipped UR5 table scenario, loaded once."""
    from vampc.scenario.load import load_scenario

    return load_scenario(UR5_SCENARIO)


@pytest.fixture
def write_scenario(tmp_path: Path) -> Callable[..., Path]:
    """Write a modified copy of a shipped scenario (absolute URDF path) into ``tmp_path``.

    ``write_scenario({"camera.frame_rate_Hz": -1.0}, name="bad.yaml", base="two_link_paper")``
    returns the written file. Overrides are dotted keys (list items by index; as keyword
    arguments ``__`` stands for the dot: ``camera__frame_rate_Hz=-1.0``); the value
    ``"<delete>"`` (:data:`DELETE`) removes the key. ``data=`` starts from that mapping instead
    of ``base``; ``text=`` writes that text verbatim.
    """

    def write(
        overrides: dict[str, Any] | None = None,
        *,
        name: str = "scenario.yaml",
        base: str = "two_link_paper",
        text: str | None = None,
        data: dict[str, Any] | None = None,
        **kw_overrides: Any,
    ) -> Path:
        path = tmp_path / name
        if text is None:
            extra = {k.replace("__", "."): v for k, v in kw_overrides.items()}
            data = copy.deepcopy(data) if data is not None else scenario_dict(base)
            apply_overrides(data, {**(overrides or {}), **extra})
            text = yaml.safe_dump(data, sort_keys=False)
        path.write_text(text, encoding="utf-8")
        return path

    return write
