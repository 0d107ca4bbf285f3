"""Tests of vampc.scenario.schema: the schema, its error messages, and docs/scenarios.md."""

from __future__ import annotations

import copy
import dataclasses
import math
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from scenario_overrides import DELETE, apply_overrides

from vampc.errors import ConfigError
from vampc.scenario import schema as config_module
from vampc.scenario.load import load_scenario
from vampc.scenario.schema import (
    CameraConfig,
    EyeToHandConfig,
    PhaseConfig,
    PlaneConfig,
    RobotConfig,
    ScenarioConfig,
    SimulationConfig,
    parse_scenario_dict,
    schema_markdown,
)

REPO_ROOT = Path(__file__).resolve().parents[1]
FILE = "my_scenario.yaml"


def modified(data: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """A deep copy of ``data`` with dotted keys set (or removed with ``DELETE``)."""
    return apply_overrides(copy.deepcopy(data), overrides)


def expect_config_error(data: Any, key: str | None, match: str) -> ConfigError:
    """parse_scenario_dict(data) raises a ConfigError naming FILE and ``key`` (dotted)."""
    with pytest.raises(ConfigError, match=match) as info:
        parse_scenario_dict(data, file=FILE)
    err = info.value
    assert err.file == Path(FILE)
    assert err.key == key
    message = str(err)
    assert message.startswith(FILE + ": ")
    if key is not None:
        assert f"key '{key}'" in message
    return err


def field_names(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


# --------------------------------------------------------------------------------------------------
# Valid scenarios
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["two_link_paper", "ur5_table"])
def test_shipped_scenarios_parse(name: str) -> None:
    import yaml

    path = REPO_ROOT / "scenarios" / f"{name}.yaml"
    cfg = parse_scenario_dict(yaml.safe_load(path.read_text(encoding="utf-8")), file=path)
    assert isinstance(cfg, ScenarioConfig)
    assert cfg.name == name
    assert cfg.simulation.plant_rate_Hz == 1000.0
    assert cfg.camera.frame_rate_Hz == 50.0


def test_config_is_frozen(paper_data: dict[str, Any]) -> None:
    cfg = parse_scenario_dict(paper_data, file=FILE)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.name = "other"  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.camera.frame_rate_Hz = 10.0  # type: ignore[misc]


def test_minimal_scenario_gets_the_documented_defaults(paper_data: dict[str, Any]) -> None:
    required = {k: paper_data[k] for k in ("robot", "initial_state", "camera", "features")}
    required["trajectory"] = paper_data["trajectory"]
    cfg = parse_scenario_dict(required, file=FILE)
    assert cfg.name == "scenario"
    assert cfg.simulation == SimulationConfig(duration_s=5.0, plant_rate_Hz=1000.0, seed=0)
    assert cfg.force_sensor.rate_Hz == 1000.0
    assert cfg.force_sensor.noise_std_N == 0.0
    assert cfg.environment.planes == []
    assert cfg.force_command.segments == []
    assert cfg.controller.name == "ibvs"
    assert cfg.metrics.convergence_tolerance_px == 5.0
    assert cfg.metrics.approach_phase == "approach"
    assert (cfg.metrics.settle_window_s, cfg.metrics.release_force_N) == (1.0, 0.1)


def test_vectors_are_tuples(paper_data: dict[str, Any]) -> None:
    cfg = parse_scenario_dict(paper_data, file=FILE)
    assert cfg.robot.gravity_m_s2 == (0.0, -9.81, 0.0)
    assert cfg.camera.eye_to_hand is not None
    assert cfg.camera.eye_to_hand.position_world_m == (0.0, 0.0, -2.0)
    assert cfg.features.points_m == [(0.0, 0.0, 0.0)]


# --------------------------------------------------------------------------------------------------
# Error paths: every message names the file and the dotted key
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("key", "parent"),
    [
        ("bogus", ScenarioConfig),
        ("robot.ee_fram", RobotConfig),  # a typo
        ("camera.frame_rate", CameraConfig),  # unit missing from the name
        ("camera.eye_to_hand.bogus", EyeToHandConfig),
        ("trajectory.phases.1.bogus", PhaseConfig),
        ("environment.planes.0.bogus", PlaneConfig),
        ("simulation.bogus", SimulationConfig),
    ],
)
def test_unknown_key_lists_the_expected_keys(
    paper_data: dict[str, Any], key: str, parent: type
) -> None:
    last = key.rsplit(".", 1)[-1]
    err = expect_config_error(modified(paper_data, {key: 1}), key, f"unknown key '{last}'")
    expected = re.search(r"expected one of: (.*)$", str(err))
    assert expected is not None, str(err)
    assert expected.group(1).split(", ") == field_names(parent)


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("camera.frame_rate_Hz", "fast", r"valid number.*'fast'"),
        ("simulation.seed", "x", r"valid integer.*'x'"),
        ("simulation.seed", 1.5, r"valid integer"),
        ("name", 5, r"valid string"),
        ("camera", 5, r"dictionary"),
        ("robot", None, r"dictionary"),
        ("trajectory.phases", "approach", r"valid list"),
        ("trajectory.phases.0.kind", "jump", r"'hold', 'linear' or 'min_jerk'"),
        ("camera.eye_to_hand.rpy_rad.1", "a", r"valid number"),
        ("camera.resolution_px.0", 1280.5, r"valid integer"),
        ("robot.locked_q_rad.joint1", "b", r"valid number"),
        ("controller.params", [1], r"valid dictionary"),
    ],
)
def test_wrong_type(paper_data: dict[str, Any], key: str, value: Any, match: str) -> None:
    expect_config_error(modified(paper_data, {key: value}), key, match)


def test_wrong_type_in_scalar_or_list_field_names_the_field(paper_data: dict[str, Any]) -> None:
    with pytest.raises(ConfigError) as info:
        parse_scenario_dict(modified(paper_data, {"robot.torque_limit_Nm": "big"}), file=FILE)
    assert info.value.key == "robot.torque_limit_Nm"


def test_boolean_is_not_a_number(paper_data: dict[str, Any]) -> None:
    expect_config_error(
        modified(paper_data, {"camera.frame_rate_Hz": True}), "camera.frame_rate_Hz", "number"
    )


@pytest.mark.parametrize(
    "key", ["camera.frame_rate_Hz", "simulation.plant_rate_Hz", "force_sensor.rate_Hz"]
)
@pytest.mark.parametrize("value", [-50.0, 0.0, math.nan, math.inf])
def test_rates_must_be_positive_and_finite(
    paper_data: dict[str, Any], key: str, value: float
) -> None:
    expect_config_error(modified(paper_data, {key: value}), key, r"must be a finite number > 0")


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("simulation.duration_s", -1.0, r"must be a finite number > 0"),
        ("camera.fx_px", -600.0, r"must be a finite number > 0"),
        ("camera.pixel_noise_std_px", -1.0, r"must be >= 0"),
        ("force_sensor.noise_std_N", -0.1, r"must be >= 0"),
        ("camera.resolution_px", [0, 720], r"resolution must be positive"),
    ],
)
def test_out_of_range_values(paper_data: dict[str, Any], key: str, value: Any, match: str) -> None:
    data = modified(paper_data, {key: value})
    if key == "camera.fx_px":
        data = modified(data, {"camera.focal_length_mm": DELETE, "camera.pixels_per_mm": DELETE})
    expect_config_error(data, key, match)


@pytest.mark.parametrize(
    "overrides",
    [
        pytest.param({"robot.example_robot_data": "ur5"}, id="both"),
        pytest.param({"robot.urdf": DELETE}, id="neither"),
    ],
)
def test_exactly_one_robot_source(paper_data: dict[str, Any], overrides: dict[str, Any]) -> None:
    expect_config_error(
        modified(paper_data, overrides), "robot", r"exactly one of 'urdf' .* 'example_robot_data'"
    )


@pytest.mark.parametrize(
    "overrides",
    [
        pytest.param({"camera.eye_in_hand": {"frame": "tool"}}, id="both"),
        pytest.param({"camera.eye_to_hand": DELETE}, id="neither"),
    ],
)
def test_exactly_one_camera_pose(paper_data: dict[str, Any], overrides: dict[str, Any]) -> None:
    expect_config_error(
        modified(paper_data, overrides), "camera", r"exactly one of 'eye_to_hand' or 'eye_in_hand'"
    )


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        pytest.param({"camera.fx_px": 1000.0}, r"either as 'fx_px'", id="px-and-mm"),
        pytest.param(
            {"camera.focal_length_mm": DELETE, "camera.pixels_per_mm": DELETE},
            r"either as 'fx_px'",
            id="neither",
        ),
        pytest.param({"camera.pixels_per_mm": DELETE}, r"needs 'pixels_per_mm'", id="mm-only"),
    ],
)
def test_focal_length_given_one_way(
    paper_data: dict[str, Any], overrides: dict[str, Any], match: str
) -> None:
    expect_config_error(modified(paper_data, overrides), "camera", match)


@pytest.mark.parametrize(
    ("key", "value", "error_key", "match"),
    [
        (
            "camera.eye_to_hand.position_world_m",
            [0.0, 0.0],
            "camera.eye_to_hand.position_world_m",
            r"too few values",
        ),
        (
            "camera.eye_to_hand.position_world_m",
            [0.0, 0.0, -2.0, 1.0],
            "camera.eye_to_hand.position_world_m",
            r"at most 3",
        ),
        ("robot.gravity_m_s2", [0.0, -9.81], "robot.gravity_m_s2", r"too few values"),
        (
            "environment.planes.0.normal_world",
            [-1.0, 0.0],
            "environment.planes.0.normal_world",
            r"too few values",
        ),
        ("features.points_m", [[0.0, 0.0]], "features.points_m.0", r"too few values"),
        ("camera.resolution_px", [1280], "camera.resolution_px", r"too few values"),
    ],
)
def test_wrong_vector_length(
    paper_data: dict[str, Any], key: str, value: Any, error_key: str, match: str
) -> None:
    expect_config_error(modified(paper_data, {key: value}), error_key, match)


@pytest.mark.parametrize(
    "key",
    ["camera", "camera.resolution_px", "initial_state.q_rad", "trajectory.phases.0.start_s"],
)
def test_missing_required_key(paper_data: dict[str, Any], key: str) -> None:
    expect_config_error(modified(paper_data, {key: DELETE}), key, r"required key is missing")


def test_empty_feature_list(paper_data: dict[str, Any]) -> None:
    expect_config_error(
        modified(paper_data, {"features.points_m": []}), "features", r"at least one point"
    )


@pytest.mark.parametrize("data", [[1, 2], None, "robot: x", 3.0])
def test_scenario_must_be_a_mapping(data: Any) -> None:
    expect_config_error(data, None, r"must be a mapping of keys")


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        ({"bogus": 1}, "bogus"),
        ({"camera.frame_rate_Hz": -50.0}, "camera.frame_rate_Hz"),
        (
            {"camera.eye_to_hand.position_world_m": [0.0, 0.0]},
            "camera.eye_to_hand.position_world_m",
        ),
    ],
)
def test_load_scenario_names_the_file(write_scenario, overrides: dict[str, Any], key: str) -> None:
    path = write_scenario(overrides, name="broken.yaml")
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert info.value.file == path
    assert info.value.key == key
    assert str(info.value).startswith(f"{path}: key '{key}': ")


# --------------------------------------------------------------------------------------------------
# docs/scenarios.md is generated from the schema
# --------------------------------------------------------------------------------------------------


def test_schema_doc_is_up_to_date() -> None:
    doc = (REPO_ROOT / "docs" / "scenarios.md").read_text(encoding="utf-8")
    assert doc == schema_markdown(), (
        "docs/scenarios.md is out of date: run "
        "`python -m vampc.scenario.schema > docs/scenarios.md`"
    )


def test_documented_generator_command_prints_the_schema() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "vampc.scenario.schema"],
        capture_output=True,
        text=True,
        check=True,
        cwd=REPO_ROOT,
    )
    assert result.stdout == schema_markdown()


def test_schema_doc_covers_every_config_class_and_field() -> None:
    doc = schema_markdown()
    classes = [
        getattr(config_module, name)
        for name in config_module.__all__
        if dataclasses.is_dataclass(getattr(config_module, name))
    ]
    assert len(classes) >= 15
    for cls in classes:
        assert f"({cls.__name__})" in doc, cls.__name__
        for name in field_names(cls):
            rows = [line for line in doc.splitlines() if line.startswith(f"| `{name}` |")]
            assert rows, f"{cls.__name__}.{name} is not documented"
            # every row has a meaning (the class docstring documents the attribute)
            assert all(not row.rstrip().endswith("|  |") for row in rows), rows


# --------------------------------------------------------------------------------------------------
# Ranges of every numeric key (issue 9)
# --------------------------------------------------------------------------------------------------

NAN, INF = math.nan, math.inf


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("simulation.seed", -1, r"must be an integer >= 0 \(numpy seeds are non-negative\)"),
        ("simulation.duration_s", NAN, r"must be a finite number > 0"),
        ("simulation.duration_s", INF, r"must be a finite number > 0"),
        ("metrics.convergence_tolerance_px", NAN, r"must be a finite number > 0, got nan"),
        ("metrics.convergence_tolerance_px", -1.0, r"must be a finite number > 0, got -1.0"),
        ("metrics.convergence_tolerance_px", 0.0, r"must be a finite number > 0"),
        ("metrics.settle_window_s", 0.0, r"must be a finite number > 0"),
        ("metrics.release_force_N", NAN, r"must be a finite number > 0, got nan"),
        ("robot.gravity_m_s2.1", NAN, r"must be a number, got NaN"),
        ("robot.gravity_m_s2.1", -INF, r"must be a finite number, got -inf"),
        ("robot.locked_q_rad.joint1", INF, r"must be a finite number"),
        ("robot.torque_limit_Nm", 0.0, r"must be a number > 0 \(.inf for no limit\)"),
        ("robot.torque_limit_Nm", NAN, r"must be a number, got NaN"),
        ("robot.velocity_limit_rad_s", -1.0, r"must be a number > 0"),
        ("robot.acceleration_limit_rad_s2", NAN, r"must be a number, got NaN"),
        ("robot.acceleration_limit_rad_s2", 0.0, r"must be a number > 0"),
        ("robot.position_lower_rad", NAN, r"must be a number, got NaN"),
        ("initial_state.q_rad.0", INF, r"must be a finite number"),
        ("initial_state.dq_rad_s", [0.0, NAN], r"must be a number, got NaN"),
        ("camera.principal_point_px.0", INF, r"must be a finite number"),
        ("camera.image_upper_px", [0.0, 720.0], r"must exceed image_lower_px = \[0.0, 0.0\]"),
        ("camera.eye_to_hand.position_world_m.2", NAN, r"must be a number, got NaN"),
        ("camera.eye_to_hand.rpy_rad.0", INF, r"must be a finite number"),
        ("features.points_m.0.0", INF, r"must be a finite number"),
        ("environment.planes.0.stiffness_N_per_m", -1.0, r"must be >= 0"),
        ("environment.planes.0.damping_Ns_per_m", NAN, r"must be >= 0"),
        ("environment.planes.0.point_world_m.0", INF, r"must be a finite number"),
        ("force_sensor.bias_N", [NAN, 0.0, 0.0], r"must be a number, got NaN"),
        ("trajectory.phases.0.start_s", -1.0, r"must be >= 0"),
        ("trajectory.phases.1.end_s", 1.0, r"must be after start_s = 1.5, got 1.0"),
        ("trajectory.phases.0.from_m.1", INF, r"must be a finite number"),
        ("trajectory.rpy_rad", [0.0, NAN, 0.0], r"must be a number, got NaN"),
        ("force_command.segments.0.force_N", -1.0, r"must be >= 0"),
        ("force_command.segments.0.end_s", 2.0, r"must be after start_s = 2.0"),
        ("force_command.ramp_s", -0.1, r"must be >= 0"),
        ("force_command.direction_world.0", NAN, r"must be a number, got NaN"),
    ],
)
def test_every_numeric_key_has_its_range(
    paper_data: dict[str, Any], key: str, value: Any, match: str
) -> None:
    error_key = key
    if isinstance(value, list) and not key.startswith("camera.image"):  # the element is named
        error_key = f"{key}.{next(i for i, x in enumerate(value) if math.isnan(x))}"
    expect_config_error(modified(paper_data, {key: value}), error_key, match)


# Fields whose type is a bare number on purpose: position limits (NaN refused, +-inf means "no
# limit"); the resolution (an integer checked by CameraConfig's validator: > 0).
_UNBOUNDED_NUMBERS = {
    ("RobotConfig", "position_lower_rad"),
    ("RobotConfig", "position_upper_rad"),
    ("CameraConfig", "resolution_px"),
}


def _leaf_types(tp: Any) -> list[Any]:
    """The scalar types inside a field type (unions, lists, tuples, dicts; Annotated kept)."""
    import typing

    origin = typing.get_origin(tp)
    if origin is typing.Annotated:
        return [tp]
    if origin is not None:
        return [leaf for arg in typing.get_args(tp) for leaf in _leaf_types(arg)]
    return [tp]


def test_no_numeric_field_lacks_a_range() -> None:
    """Every float field is FiniteNum, PositiveNum, NonNegativeNum or PositiveOrInfNum, every
    int field NonNegativeInt (or in the short list above): a new field cannot forget its range."""
    import typing

    from vampc.params import Int, Num

    classes = [
        getattr(config_module, name)
        for name in config_module.__all__
        if dataclasses.is_dataclass(getattr(config_module, name))
    ]
    bare = []
    for cls in classes:
        hints = typing.get_type_hints(cls, include_extras=True)
        for f in dataclasses.fields(cls):
            if (cls.__name__, f.name) in _UNBOUNDED_NUMBERS:
                continue
            leaves = _leaf_types(hints[f.name])
            if any(leaf in (float, int) or leaf == Num or leaf == Int for leaf in leaves):
                bare.append(f"{cls.__name__}.{f.name}")
    assert len(classes) >= 15
    assert bare == [], f"numeric fields without a range: {bare}"


@pytest.mark.parametrize(
    ("overrides", "key", "match"),
    [
        (
            {"simulation.plant_rate_Hz": 20.0},
            "simulation.plant_rate_Hz",
            r"20 Hz is slower than camera.frame_rate_Hz = 50 Hz: .*raise plant_rate_Hz or lower "
            r"camera.frame_rate_Hz",
        ),
        (
            {"force_sensor.rate_Hz": 2000.0},
            "simulation.plant_rate_Hz",
            r"1000 Hz is slower than force_sensor.rate_Hz = 2000 Hz",
        ),
        (
            {"controller.params.proposed.rate_Hz": 1e6},
            "controller.params.proposed.rate_Hz",
            r"1e\+06 Hz is faster than the plant \(simulation.plant_rate_Hz = 1000 Hz\): .*lower "
            r"rate_Hz",
        ),
    ],
)
def test_the_plant_is_at_least_as_fast_as_the_sensors_and_controllers(
    paper_data: dict[str, Any], overrides: dict[str, Any], key: str, match: str
) -> None:
    expect_config_error(modified(paper_data, overrides), key, match)


def test_a_controller_rate_of_the_wrong_type_is_left_to_its_parameter_class(
    paper_data: dict[str, Any],
) -> None:
    cfg = parse_scenario_dict(
        modified(paper_data, {"controller.params.proposed.rate_Hz": "fast"}), file=FILE
    )
    assert cfg.controller.params["proposed"]["rate_Hz"] == "fast"
