"""The three scripts of examples/ run, each in a fresh process, and print what they promise."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
TIMEOUT_S = 120


def run_example(script: str, *args: str) -> str:
    """Run ``examples/SCRIPT ARGS`` from the repository root; it must exit 0. Its stdout."""
    result = subprocess.run(
        [sys.executable, str(REPO_ROOT / "examples" / script), *args],
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        cwd=REPO_ROOT,
    )
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    return result.stdout


def test_closed_loop(tmp_path: Path) -> None:
    figure = tmp_path / "force.png"
    out = run_example("closed_loop.py", "--figure", str(figure))
    assert "s(0) = [650. 433.] px" in out  # the paper's start, as docs/paper_notes.md reads it
    converged = re.search(r"convergence time \(image error < 5\.0 px\): ([0-9.]+) s", out)
    assert converged is not None, out
    assert 0.0 < float(converged.group(1)) < 1.5  # Section 5.2: about 0.8 s
    peak = re.search(r"peak F_n: ([0-9.]+) N \(F_d = 10\.0 N\)", out)
    assert peak is not None, out
    assert 9.0 < float(peak.group(1)) < 11.0
    torque = re.search(r"max \|commanded torque\|: ([0-9.]+) N m \(limit 20\.0\)", out)
    assert torque is not None and float(torque.group(1)) <= 20.0, out
    assert figure.stat().st_size > 0


def test_custom_controller() -> None:
    out = run_example("custom_controller.py")
    assert "registered controllers: classical, ibvs, joint_pd, proposed, pvfc" in out
    row = re.search(r"approach convergence time \[s\]\s+(\S+)\s+(\S+)", out)
    assert row is not None, out
    ibvs_s, joint_pd_s = (float(x) for x in row.groups())  # both converge ("n/a" otherwise)
    assert 0.0 < ibvs_s < 1.5 and 0.0 < joint_pd_s < 1.5
    violation = re.search(r"torque limit violation \[N m\]\s+(\S+)\s+(\S+)", out)
    assert violation is not None and violation.groups() == ("0", "0"), out


@pytest.mark.parametrize("time_s", ["2.5", "0"])
def test_mpc_one_state(time_s: str) -> None:
    out = run_example("mpc_one_state.py", "--time", time_s)
    assert f"state at t = {float(time_s)} s" in out
    assert re.search(r"QP: 10 variables \(u_0 \.\. u_\{N_c-1\}\), \d+ rows", out), out
    assert re.search(r"solver proxsuite \(rti\): status rti, 1 SQP iteration\(s\)", out), out
    assert "exact cost J = " in out
    forces = re.search(r"predicted F_i \[N\], i = 1 \.\. N_p: \[([^\]]*)\]", out)
    assert forces is not None, out
    predicted_N = [float(f) for f in forces.group(1).split()]
    if time_s == "2.5":  # pressing 10 N on the wall: the plan tracks F_d, under the bound
        # F* + delta_f - force_margin_N = 10.3 N (docs/mpc.md)
        assert all(9.0 < f < 10.3 + 1e-3 for f in predicted_N), predicted_N
    else:  # the start, in free space: no command, F_i <= delta_f = 0.5 N
        assert predicted_N[0] == 0.0 and max(predicted_N) <= 0.5 + 1e-3, predicted_N
