"""vampc solves its QPs with ProxSuite's portable build (reproducible rounding, issue 9)."""

import subprocess
import sys


def test_fresh_process_loads_the_portable_proxsuite_build() -> None:
    code = (
        "import vampc.controllers.mpc.qp as q, proxsuite.instructionset as i; "
        "print(q.PROXSUITE_MODULE, callable(i.has_AVX2))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.split()
    # the real CPU probe is back after the import
    assert out == ["proxsuite.proxsuite_pywrap", "True"]
