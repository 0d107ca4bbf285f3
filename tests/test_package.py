"""The package's public API: lazy, complete, and light to import."""

from __future__ import annotations

import subprocess
import sys

import vampc


def test_every_public_name_resolves() -> None:
    for name in vampc.__all__:
        assert getattr(vampc, name) is not None, name


def test_load_scenario_entry_point() -> None:
    scenario = vampc.load_scenario(None)
    assert scenario.features(scenario.initial_q).shape == (2,)
    assert scenario.feature_jacobian(scenario.initial_q).shape == (2, 2)


def test_import_vampc_loads_no_heavy_module() -> None:
    code = (
        "import sys, vampc; "
        "heavy = [m for m in ('pinocchio', 'proxsuite', 'casadi', 'meshcat', 'matplotlib', "
        "'pydantic', 'mujoco', 'dask', 'distributed', 'pyarrow') if m in sys.modules]; "
        "print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_mujoco_is_imported_only_by_the_mujoco_plant() -> None:
    """A Pinocchio-plant run (the default engine) does not import mujoco."""
    code = (
        "import sys; from vampc.scenario.load import load_scenario; "
        "from vampc.sim.loop import simulate; "
        "simulate(load_scenario(None), 'ibvs', duration_s=0.01); "
        "print('mujoco' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
