"""Figures of a run and of a comparison: files exist, decode, and are not blank."""

from __future__ import annotations

import dataclasses
import threading
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from vampc.analysis.plots import FIGURE_NAMES, write_comparison_figures, write_run_figures
from vampc.errors import ConfigError
from vampc.scenario.load import SCENARIO_DIR, load_scenario
from vampc.sim.loop import Log, simulate


@pytest.fixture(scope="module")
def two_link_run():
    scenario = load_scenario()
    return scenario, simulate(scenario, "ibvs", duration_s=2.5)


@pytest.fixture(scope="module")
def ur5_run():
    scenario = load_scenario(SCENARIO_DIR / "ur5_table.yaml")
    return scenario, simulate(scenario, "ibvs", duration_s=1.0)


def _check_png(path: Path) -> None:
    assert path.is_file() and path.suffix == ".png"
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    image = imread(path)
    assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 500
    rgb = image[..., :3].reshape(-1, 3)
    assert np.ptp(rgb, axis=0).max() > 0.5, f"{path.name} is a single colour"
    # more than a frame and a title: a fair share of the pixels are not background
    assert np.mean(np.any(rgb < 0.9, axis=1)) > 0.01, f"{path.name} is nearly empty"


def _check_svg(path: Path) -> None:
    assert path.is_file() and path.suffix == ".svg"
    root = ET.parse(path).getroot()
    assert root.tag.endswith("svg")
    assert sum(1 for el in root.iter() if el.tag.endswith("path")) > 20
    assert path.stat().st_size > 10_000


def _check_set(paths: list[Path], out: Path, fmt: str) -> None:
    assert paths == [out / f"{name}.{fmt}" for name in FIGURE_NAMES]
    for path in paths:
        (_check_png if fmt == "png" else _check_svg)(path)


def test_run_figures_two_link_png(two_link_run, tmp_path: Path) -> None:
    scenario, log = two_link_run
    out = tmp_path / "figs"  # created on demand
    _check_set(write_run_figures(log, scenario, out), out, "png")


def test_run_figures_two_link_svg(two_link_run, tmp_path: Path) -> None:
    scenario, log = two_link_run
    _check_set(write_run_figures(log, scenario, tmp_path, fmt="svg"), tmp_path, "svg")


def test_run_figures_ur5_spatial(ur5_run, tmp_path: Path) -> None:
    scenario, log = ur5_run
    _check_set(write_run_figures(log, scenario, tmp_path), tmp_path, "png")


def test_comparison_figures_two_runs(two_link_run, tmp_path: Path) -> None:
    scenario, log = two_link_run
    # a second, different run: the same log with a lagging feature trajectory and a force
    shifted = dataclasses.replace(
        log,
        true_features_px=log.true_features_px + 20.0,
        force_world_N=log.force_world_N + np.array([5.0, 0.0, 0.0]),
        tau_Nm=np.clip(2.0 * log.tau_Nm, -20.0, 20.0),
        tau_cmd_Nm=2.0 * log.tau_cmd_Nm,
    )
    logs: dict[str, Log] = {"ibvs": log, "ibvs (shifted)": shifted}
    _check_set(write_comparison_figures(logs, scenario, tmp_path), tmp_path, "png")


def test_comparison_svg_ur5(ur5_run, tmp_path: Path) -> None:
    scenario, log = ur5_run
    logs = {"a": log, "b": dataclasses.replace(log, position_world=log.position_world + 0.01)}
    _check_set(write_comparison_figures(logs, scenario, tmp_path, fmt="svg"), tmp_path, "svg")


@pytest.mark.parametrize("fmt", ["pdf", "jpg", "", "PNG "])
def test_bad_format_is_a_config_error(two_link_run, tmp_path: Path, fmt: str) -> None:
    scenario, log = two_link_run
    with pytest.raises(ConfigError, match="fmt") as info:
        write_run_figures(log, scenario, tmp_path, fmt=fmt)
    assert "png" in str(info.value) and "svg" in str(info.value)
    assert not list(tmp_path.iterdir())  # nothing written
    with pytest.raises(ConfigError, match="fmt"):
        write_comparison_figures({"x": log}, scenario, tmp_path, fmt=fmt)


def test_empty_comparison_is_a_config_error(two_link_run, tmp_path: Path) -> None:
    scenario, _ = two_link_run
    with pytest.raises(ConfigError):
        write_comparison_figures({}, scenario, tmp_path)


def test_figures_from_threads(two_link_run, tmp_path: Path) -> None:
    """No pyplot global state: two threads draw at once."""
    scenario, log = two_link_run
    short = dataclasses.replace(
        log,
        **{
            f.name: getattr(log, f.name)[:500]
            for f in dataclasses.fields(log)
            if isinstance(getattr(log, f.name), np.ndarray)
            and getattr(log, f.name).shape[:1] == log.t_s.shape
        },
    )
    errors: list[BaseException] = []

    def work(i: int) -> None:
        try:
            write_run_figures(short, scenario, tmp_path / str(i))
        except BaseException as e:  # pragma: no cover - reported below
            errors.append(e)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    for i in range(2):
        _check_set([tmp_path / str(i) / f"{n}.png" for n in FIGURE_NAMES], tmp_path / str(i), "png")
