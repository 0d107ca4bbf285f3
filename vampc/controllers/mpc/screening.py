"""The row screening's constants and working-set sizes (``SQPSettings.row_screening``).

:class:`~vampc.controllers.mpc.qp.ScreenedQPSolver` solves the hard stage's QP on a working set
of rows and checks the others at the solution (docs/mpc.md, "Row screening"). This module holds
what both the solver and the memory estimate (:func:`~vampc.controllers.mpc.problem.dense_qp_size`)
need, without ProxSuite.
"""

from __future__ import annotations

__all__ = [
    "SCREENING_MARGIN",
    "SCREENING_MIN_ROWS",
    "SCREENING_ROUNDS",
    "working_set_capacities",
]

#: Distance from a bound within which a row joins the working set: of the row scaled to unit
#: norm, at the starting point (variable units: rad/s^2 for U, rad/s in the velocity changes).
#: Measured on the hard QPs of 5 s closed loops replayed alone (docs/performance.md, "Row
#: screening"): 0.05-0.3 gave the same medians within 15 %; at 0.05 up to 28 of 251 UR5 QPs at
#: N = 20 needed a second round; at 0.5 the working set triples (a family of rows sits 0.3-0.5
#: from its bounds) and the median grows by a quarter. It decides how often a QP is solved again,
#: never the solution.
SCREENING_MARGIN = 0.1
#: Rounds on a growing working set before the QP is solved on every row (those replays: 1-144
#: of 251 QPs needed a second round, none more than four).
SCREENING_ROUNDS = 3
#: Rows of the smallest working-set QP (each is about half the one before).
SCREENING_MIN_ROWS = 8


def working_set_capacities(n_rows: int) -> tuple[int, ...]:
    """Row counts of the working-set QPs of a hard stage of ``n_rows`` rows, largest first.

    ``ceil(n_rows / 2)``, then halved (rounded up) while at least :data:`SCREENING_MIN_ROWS`;
    a working set of more rows is solved on every row.

    Args:
        n_rows: The hard stage's rows (ProxSuite's ``n_in``).
    """
    sizes = []
    size = (int(n_rows) + 1) // 2
    while size >= SCREENING_MIN_ROWS:
        sizes.append(size)
        size = (size + 1) // 2
    return tuple(sizes)
