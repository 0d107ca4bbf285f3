"""Cost of one ForceEstimator.update (docs/force_estimation.md, "Cost").

Usage::

    PYTHONPATH=. python benchmarks/force_estimation.py [--repeats R]

A probe goes from 3 cm in front of the paper's wall (x = 1.5 m, 10000 N/m) 2 mm into a wall of
3000 N/m and holds, with 0.1 N of sensor noise: 1 s of free space (tare), the approach inside
the clearance, contact (least squares). The forces and positions are computed first; each phase
is then replayed R times from a fresh estimator and the best thread CPU time per update is kept
(the least noisy measurement on a shared machine).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from vampc.controllers.force_estimation import ForceEstimationParams, ForceEstimator
from vampc.model.contact import ContactPlane, Environment

DT_S = 1e-3


def _samples() -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(phase, raw force, position) of the probe, one per 1 ms."""
    truth = ContactPlane((1.5, 0.0, 0.0), (-1.0, 0.0, 0.0), 3000.0, 0.57)
    rng = np.random.default_rng(0)
    out = []
    x, held = 1.47, 0
    for i in range(3000):
        v = 0.0 if i < 1000 else (0.05 if x < 1.499 else 0.01)
        if x >= 1.502:
            v, held = 0.0, held + 1
        x = min(x + v * DT_S, 1.502)
        p = np.array([x, 0.3, -0.1])
        f = truth.force_on_environment(p, np.array([v, 0.0, 0.0])) + rng.normal(0.0, 0.1, 3)
        phase = "free space" if 1.5 - x > 0.02 else ("contact" if x > 1.5 else "near wall")
        out.append((phase, f, p))
    return out


def main() -> None:
    """Print the best CPU time per update of each phase, us."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    samples = _samples()
    environment = Environment((ContactPlane((1.5, 0.0, 0.0), (-1.0, 0.0, 0.0), 10000.0, 0.57),))
    direction = np.array([1.0, 0.0, 0.0])
    params = ForceEstimationParams()
    best: dict[str, float] = {}
    counts = {phase: sum(s[0] == phase for s in samples) for phase, _, _ in samples}
    for _ in range(args.repeats):
        est = ForceEstimator(environment, params, rate_Hz=1.0 / DT_S)
        spent = dict.fromkeys(counts, 0.0)
        for phase, f, p in samples:
            t0 = time.thread_time()
            est.update(f, True, p, direction, DT_S)
            spent[phase] += time.thread_time() - t0
        for phase, total in spent.items():
            per = total / counts[phase] * 1e6
            best[phase] = min(best.get(phase, per), per)
    for phase, us in best.items():
        print(f"{phase:>10}: {us:5.2f} us/update ({counts[phase]} updates)")
    print(f"final estimate: {est.estimate}")


if __name__ == "__main__":
    main()
