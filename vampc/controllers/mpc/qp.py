"""Quadratic programmes of the SQP and their ProxSuite solver (allocated once, warm-started).

:class:`QPProblem` is the inspectable data of one dense QP in ProxSuite's form::

    min_x 1/2 x^T H x + g^T x   s.t.   A x = b (none here),   l <= C x <= u,   l_box <= x <= u_box

:class:`ProxQPSolver` owns one ``proxsuite.proxqp.dense.QP`` of fixed dimensions, created once;
each :meth:`ProxQPSolver.solve` calls ``update(...)`` and ``solve()`` with the initial guess
``WARM_START_WITH_PREVIOUS_RESULT``.

:class:`SoftQP` is the QP of one SQP iteration with soft rows (docs/mpc.md, exact L1 penalty)::

    min_{U, sigma} 1/2 U^T H U + g^T U + rho^T sigma
    s.t.  lower_r <= G_r U <= upper_r                         (hard rows)
          lower_r - sigma_r <= G_r U <= upper_r + sigma_r     (soft rows), sigma >= 0, box on U

It is solved in two stages with two ProxSuite objects, both allocated once:

1. the *hard* QP (no slacks, every row hard; n = N_c n variables). If it is solved and every
   soft row's multiplier satisfies ``|z_r| <= rho_r``, its solution with ``sigma = 0`` satisfies
   the KKT conditions of the L1 problem above, so it *is* the L1 solution (exact penalty);
   (``rho_r``: the penalty of row r; one for all rows, or one per row). If it runs out of its
   iterations with every such multiplier within its penalty, it runs again from its iterate,
   up to ``_HARD_CONTINUATIONS`` times (no slack is needed, only iterations); still out of
   iterations after that with an iterate that meets every row to ``eps_abs``, that iterate is
   the result (feasible, short of optimality only: the elastic QP would have nothing to relax);
2. otherwise, if the hard stage was solved with some soft multipliers above their penalties,
   the *selective* elastic QP: slacks on those rows only, more in up to ``_SELECTIVE_ROUNDS``
   rounds while a row without one has its multiplier above its penalty (the same argument);
3. otherwise the *elastic* QP with one slack per soft row (a two-sided row is split into its
   two one-sided rows sharing the slack), a tiny Hessian regularisation on the slacks.

Given :class:`~vampc.controllers.mpc.variables.VelocityVariables` (``SQPSettings.qp_variables``),
both stages solve the same QP in the velocity changes ``y``, ``U = T y``: the caller fills the
QP in U as always, and the solution is returned in U.

Slack variables are expensive in a dense QP (each adds a variable and an active box row), and
the hard QP is feasible in nearly every MPC call, so this keeps the common case small
(docs/performance.md) while defining exactly the programme of docs/mpc.md.

Both stages hand ProxSuite the rows scaled to unit norm (``G_r / ||G_r||`` and the bounds alike;
the slack columns of the elastic stage carry ``1 / ||G_r||`` so that the slacks keep their
units): the row norms change by orders of magnitude between calls (contact, the force rows'
``K_fm`` factor) while ProxSuite's preconditioner is computed once, and the many nearly parallel
force rows of the sub-steps made some QPs take thousands of iterations without it.

vampc loads ProxSuite's portable build, not the AVX2/AVX-512 build ProxSuite picks for the CPU
(:func:`_import_portable_proxsuite`, :data:`PROXSUITE_MODULE`): the same run then gives the same
log bit for bit in every process (issue 9).
"""

from __future__ import annotations

import math
import sys
import time
import types
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from vampc.controllers.mpc.screening import (
    SCREENING_MARGIN,
    SCREENING_ROUNDS,
    working_set_capacities,
)
from vampc.controllers.mpc.variables import VelocityVariables
from vampc.errors import SolverError


def _import_portable_proxsuite() -> Any:
    """Import ProxSuite with its portable (SSE2) build rather than its AVX2/AVX-512 build.

    ProxSuite's ``__init__`` loads ``proxsuite_pywrap_avx512`` or ``_avx2`` when
    ``proxsuite.instructionset`` reports the CPU feature. Those builds allocate the dense QP
    workspace (LDLT storage among others) with 16-byte alignment (``Alloc<SimdAlignedSystemAlloc>::
    min_align`` in ``proxsuite/linalg/dense/ldlt.hpp`` takes the smaller of 16 and the SIMD width)
    while their kernels use 32/64-byte packets, so a solve's rounding depends on where malloc put
    the workspace modulo 64, that is on the process's heap history: the same QP gave solutions
    1e-12 apart, and the closed loop amplified that to 5e-6 N from t = 0.70 s (issue 9). The
    portable build's 16-byte packets are always aligned (glibc's malloc guarantees 16), so its
    results do not depend on addresses. Its solves are as fast on the shipped scenarios (median
    MPC step within 10 %).

    Only the CPU probe is replaced, only while ProxSuite's ``__init__`` runs. If ProxSuite was
    imported before vampc (by the user), its choice stays (two builds cannot be loaded in one
    process): results are then reproducible to about 1e-5 only.
    """
    probe = None
    if "proxsuite" not in sys.modules:
        probe = types.ModuleType("proxsuite.instructionset")
        probe.has_AVX512F = probe.has_AVX2 = lambda: False  # type: ignore[attr-defined]
        sys.modules["proxsuite.instructionset"] = probe
    try:
        import proxsuite as module
    finally:
        if probe is not None and sys.modules.get("proxsuite.instructionset") is probe:
            del sys.modules["proxsuite.instructionset"]
    return module


proxsuite = _import_portable_proxsuite()
proxqp = proxsuite.proxqp
#: The ProxSuite extension module in use (``proxsuite.proxsuite_pywrap`` unless ProxSuite was
#: imported before vampc).
PROXSUITE_MODULE: str = getattr(getattr(proxsuite, "_submodule", None), "__name__", "unknown")

__all__ = [
    "DEADLINE_CLOCK",
    "HARD_FEASIBILITY_TOL",
    "INFINITY",
    "PROXSUITE_MODULE",
    "ProxQPSolver",
    "QPProblem",
    "QPResult",
    "ScreenedQPSolver",
    "SoftQP",
    "SoftQPResult",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Bounds of magnitude >= this are "no bound" for ProxSuite.
INFINITY = 1e20
#: An unsolved QP whose hard rows are violated by more than this (row units) is infeasible.
HARD_FEASIBILITY_TOL = 1e-5
# Rows with a smaller norm are not scaled (all-zero rows of inactive constraints).
_MIN_ROW_NORM = 1e-12
# Hessian regularisation on the slack variables of the elastic QP (scaled objective units).
_SLACK_REGULARISATION = 1e-9
# ProxSuite's initial proximal parameters, used at init and restored at every update (see
# ProxQPSolver.solve). 1e-2 rather than ProxSuite's 1e-1 for the unit-norm rows of SoftQP: in the
# paper scenario's replay, median 6 instead of 10 ProxSuite iterations per QP, no worse tails.
_MU_IN_INITIAL = 1e-2
# ProxSuite's primal-infeasibility test (default 1e-4) fires on feasible QPs with many nearly
# parallel, nearly active rows (the force rows at consecutive sub-steps of a tool resting at
# its force bound: "primal_infeasible" with a feasible x and a 1e-3 margin). Infeasibility is
# only reported when certain; the hard stage's iteration cap still hands over quickly.
_EPS_PRIMAL_INFEASIBLE = 1e-9
# Rounds of the selective elastic QP (SoftQP._selective_elastic): slacks on the soft rows whose
# hard-stage multiplier exceeds its penalty, then on those of the last round, before the full
# elastic QP. The two-link arm at N_p = 20, N_c = 5 (t = 3.88 s): one row out of 202 needed a
# slack; the full elastic QP (212 variables, 406 rows) took 49 iterations, 69 ms.
_SELECTIVE_ROUNDS = 3
# Runs of the hard stage from its own iterate, while it runs out of iterations with every soft
# row's multiplier within its penalty, before the elastic QP (SoftQP.solve). One was enough on
# the 6-joint Panda at N = 20; the 7-joint one (scenarios/panda_7dof_eye_in_hand.yaml) at
# N = 20 needed up to 7 at the end of the approach (its hard QPs have every multiplier at 0),
# and with 1 or 3 fell to the elastic QP (830 variables, 8 s a step): 1 s of closed loop in 59
# s (1), 22 s (3), 1.3 s (10 and 30; max step 74 ms). Each run has the hard stage's own cap
# (hard_max_iterations, 50); the other N = 20 cases never continue more than once.
_HARD_CONTINUATIONS = 10
# A further run only while the last one brought the larger of ProxSuite's primal and dual
# residuals below this fraction of the run before: an infeasible hard stage (its primal
# residual stalls) goes to the elastic QP after one run more, as before; the 7-joint Panda's
# runs at N = 20 each cut the dual residual by 0.55-0.65 (3e-6 -> 1.7e-6 -> 1.0e-6, eps_abs
# 1e-6) with every row's multiplier at 0.
_CONTINUATION_PROGRESS = 0.9
# ProxSuite's primal proximal weight (its outer loop is a proximal point method on x in its
# Ruiz-equilibrated variables). Along a direction of curvature h of the equilibrated Hessian the
# outer iteration contracts the error by rho / (rho + h) only, and where the features leave
# joints nearly free (a Panda or a one/two-point UR5: scaled Hessian eigenvalues 1e-4 to 4e5,
# the floor q_u / q_x = 1e-6) h falls below ProxSuite's default 1e-6: the hard stage then ran
# into its iteration cap on feasible QPs (78 of 251 Panda steps, 197 of 251 on a two-point UR5)
# and handed over to the elastic stage (0.2-1.5 s each). 1e-9: every hard stage solved, median
# 9 / 3 ProxSuite iterations, and solutions closer to the exact QP optimum (docs/performance.md,
# "Conditioning and long horizons"); unchanged on the two-link and four-point UR5 replays.
_RHO_INITIAL = 1e-9
#: The default clock of the MPC's deadline (``SQPSettings.deadline_ms``): the CPU time of the
#: calling thread, s. On a core given to the controller it is the wall time; on a shared machine
#: it leaves out the time the OS gives other processes, so that the budget bounds the solver's
#: own work and the closed loop does not depend on the machine's load.
DEADLINE_CLOCK: Callable[[], float] = time.thread_time
# Weight of a faster newest measurement in ProxQPSolver.iteration_time_ms (a slower one is taken
# whole: the estimate is the slowest recent iteration, decaying towards faster ones).
_ITERATION_TIME_WEIGHT = 0.25
# ProxSuite's fixed work per solve (the warm start's factorisation, residuals, the result), in
# inner iterations: fitted on the UR5's N = 20 hard stage (114 x 564; 101 solves, 2-111 inner
# iterations), solve time 0.44 ms + 0.142 ms per inner iteration, about three of them. The time
# per iteration is measured as solve time / (iterations + this), so that a short solve (its
# fixed work spread over one or two iterations) and a long one give the same estimate.
_FIXED_ITERATIONS = 3
# Share of the time left that a solve under a deadline plans its iterations for: one solve's
# time per iteration exceeded the slowest recent one by up to 20 % (two-link and UR5 at N = 20,
# 2-core machine shared with other work: caches, clock frequency).
_TIME_SHARE = 0.8

_STATUS_NAMES = {
    proxqp.PROXQP_SOLVED: "solved",
    proxqp.PROXQP_MAX_ITER_REACHED: "max_iter_reached",
    proxqp.PROXQP_PRIMAL_INFEASIBLE: "primal_infeasible",
    proxqp.PROXQP_DUAL_INFEASIBLE: "dual_infeasible",
    proxqp.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: "solved_closest_primal_feasible",
    proxqp.PROXQP_NOT_RUN: "not_run",
}


@dataclass(eq=False, slots=True)
class QPProblem:
    """Data of one dense QP (see module docstring); arrays are reusable buffers.

    Attributes:
        H: Hessian, shape (n, n), symmetric positive semi-definite.
        g: Gradient, shape (n,).
        C: Inequality rows, shape (n_in, n).
        l: Row lower bounds, shape (n_in,) (``-INFINITY`` for none).
        u: Row upper bounds, shape (n_in,) (``+INFINITY`` for none).
        l_box: Variable lower bounds, shape (n,).
        u_box: Variable upper bounds, shape (n,).
        A: Equality rows (always None in vampc).
        b: Equality right-hand side (always None in vampc).
    """

    H: FloatArray
    g: FloatArray
    C: FloatArray
    l: FloatArray  # noqa: E741 - ProxSuite's name
    u: FloatArray
    l_box: FloatArray
    u_box: FloatArray
    A: FloatArray | None = None
    b: FloatArray | None = None

    @classmethod
    def zeros(cls, n: int, n_in: int) -> QPProblem:
        """A zero problem of the given dimensions (no bounds)."""
        return cls(
            H=np.zeros((n, n)),
            g=np.zeros(n),
            C=np.zeros((n_in, n)),
            l=np.full(n_in, -INFINITY),
            u=np.full(n_in, INFINITY),
            l_box=np.full(n, -INFINITY),
            u_box=np.full(n, INFINITY),
        )

    @property
    def n_variables(self) -> int:
        """Number of variables n."""
        return int(self.g.shape[0])

    @property
    def n_in(self) -> int:
        """Number of inequality rows."""
        return int(self.l.shape[0])

    def objective(self, x: FloatArray) -> float:
        """``1/2 x^T H x + g^T x``."""
        return float(0.5 * x @ self.H @ x + self.g @ x)


@dataclass(frozen=True)
class QPResult:
    """Outcome of one ProxSuite solve.

    Attributes:
        x: Primal solution, shape (n,) (a copy).
        z: Multipliers of the C rows, shape (n_in,) (> 0 at an active upper bound).
        status: ``"solved"``, ``"max_iter_reached"``, ``"primal_infeasible"``, ...
        iterations: ProxSuite iterations.
        solve_time_ms: Wall time of ``update`` + ``solve``, ms.
        deadline_hit: True if the solve was cut short by its deadline: not solved with
            iteration caps lowered by the time left, or not run at all (status ``"deadline"``,
            ``x`` the starting point) because not even one iteration fitted.
        residual: The larger of ProxSuite's primal and dual residuals at ``x`` (``info.pri_res``,
            ``info.dua_res``; the solve's convergence test compares them with ``eps_abs``); inf
            when not run.
        primal_residual: ProxSuite's primal residual at ``x`` alone (``info.pri_res``: the
            largest violation of the rows and the box, in the units of the rows handed in); inf
            when not run.
    """

    x: FloatArray
    z: FloatArray
    status: str
    iterations: int
    solve_time_ms: float
    deadline_hit: bool = False
    residual: float = math.inf
    primal_residual: float = math.inf

    @property
    def solved(self) -> bool:
        """True if ProxSuite reports the problem solved to tolerance."""
        return self.status == "solved"


def _finite(values: FloatArray, out: FloatArray | None = None) -> FloatArray:
    """``values`` clipped to ``[-INFINITY, INFINITY]`` into ``out`` (default: a new array;
    ``out=values`` clips in place; cheaper than np.clip)."""
    out = np.minimum(values, INFINITY, out=out)
    return np.maximum(out, -INFINITY, out=out)


def _rows(index: NDArray[np.intp]) -> slice | NDArray[np.intp]:
    """``index`` as a slice when it is a contiguous range (a view instead of a copy)."""
    if index.shape[0] and index[-1] - index[0] + 1 == index.shape[0]:
        return slice(int(index[0]), int(index[-1]) + 1)
    return index


def _fit(time_left_ms: float, per_iteration_ms: float | None, cap: int) -> int:
    """How many iterations of ``per_iteration_ms`` fit in ``time_left_ms``, at most ``cap``."""
    if not per_iteration_ms or per_iteration_ms * cap <= time_left_ms:
        return cap
    return min(cap, math.floor(time_left_ms / per_iteration_ms))


def _slowest_recent(previous: float | None, measured: float) -> float:
    """The conservative iteration-time estimate after a solve that measured ``measured``, ms.

    A slower measurement is taken as it is, a faster one moves the estimate by a quarter of the
    difference (an exponential average), so that the estimate is about the slowest iteration of
    the last few solves: caps from an average let the slower half of the solves overrun their
    budget (two-link at N = 20: steps of 15.7 ms in a 5 ms budget).
    """
    if previous is None or measured >= previous:
        return measured
    return previous + _ITERATION_TIME_WEIGHT * (measured - previous)


class ProxQPSolver:
    """One dense ProxSuite QP of fixed dimensions, allocated once and warm-started.

    Args:
        n_variables: Number of variables.
        n_in: Number of inequality rows (constant; pad unused rows with ``-INF <= 0 <= INF``).
        eps_abs: Absolute tolerance of ProxSuite.
        max_iterations: ProxSuite iteration cap (``settings.max_iter``, outer iterations).
        warm_start: ``"primal"`` or ``"previous_result"`` (see :meth:`solve`).
        clock: The clock of the deadlines and of :attr:`iteration_time_ms`, s (default
            :data:`DEADLINE_CLOCK`; a test may pass a fake one to make a deadline
            deterministic). ``solve_time_ms`` is wall time whatever the clock.
        box: Whether the QP has the box ``l_box <= x <= u_box`` (default). Without it
            ProxSuite carries no box rows and the problem's ``l_box``, ``u_box`` are not read
            (the hard stage in the velocity changes, whose box is rows: 17 % shorter QPs on the
            two-link arm at N = 20, 4 % on the UR5).

    Attributes:
        qp: The ``proxsuite.proxqp.dense.QP`` object (the same object for every solve).
        n_solves: Number of solves so far.
        max_iterations: The configured cap of ``settings.max_iter`` (outer iterations).
        max_inner_iterations: The configured cap of ``settings.max_iter_in`` (inner iterations
            per outer one, ProxSuite's default).
        iteration_time_ms: Measured time per ProxSuite iteration on :attr:`clock` (the inner
            iterations ProxSuite counts, :attr:`QPResult.iterations`, plus its fixed work per
            solve counted as :data:`_FIXED_ITERATIONS` more; ``solve`` only, without
            ``update``), ms: the slowest of the recent solves (a slower solve sets it, a
            faster one moves it by a quarter of the difference); before the first solve
            with a deadline, the time of the first ``init`` / ``update`` under one (a prior of
            about one iteration); None before either. Settable (a prior).
        outer_iteration_time_ms: The same per outer iteration (ProxSuite's ``iter_ext``, each
            of one or more inner iterations), ms; None before the first solve that took one.
    """

    def __init__(
        self,
        n_variables: int,
        n_in: int,
        *,
        eps_abs: float = 1e-7,
        max_iterations: int = 1000,
        warm_start: Literal["primal", "previous_result"] = "primal",
        clock: Callable[[], float] = DEADLINE_CLOCK,
        box: bool = True,
    ) -> None:
        if warm_start not in ("primal", "previous_result"):
            raise SolverError(
                f"warm_start must be 'primal' or 'previous_result', got {warm_start!r}"
            )
        self.n_variables = int(n_variables)
        self.n_in = int(n_in)
        self.warm_start = warm_start
        self.box = bool(box)
        self.qp = proxqp.dense.QP(
            self.n_variables,
            0,
            self.n_in,
            self.box,
            dense_backend=proxqp.dense.DenseBackend.PrimalDualLDLT,
        )
        settings = self.qp.settings
        settings.eps_abs = float(eps_abs)
        settings.eps_rel = 0.0
        settings.max_iter = int(max_iterations)
        settings.verbose = False
        settings.eps_primal_inf = _EPS_PRIMAL_INFEASIBLE
        settings.initial_guess = (
            proxqp.InitialGuess.WARM_START
            if warm_start == "primal"
            else proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        )
        self.max_iterations = int(max_iterations)
        self.max_inner_iterations = int(settings.max_iter_in)
        self.clock = clock
        self.iteration_time_ms: float | None = None
        self.outer_iteration_time_ms: float | None = None
        self._measured = False  # iteration_time_ms from a solve (else a prior, or None)
        self._initialised = False
        self._x_previous = np.zeros(self.n_variables)
        self.n_solves = 0

    def reset(self) -> None:
        """Drop the warm start: the next solve re-initialises the QP (same object)."""
        self._initialised = False

    def iteration_caps(self, time_left_ms: float) -> tuple[int, int]:
        """``(max_iter, max_iter_in)`` for a solve that must end within ``time_left_ms``, ms.

        ProxSuite counts no time: ``max_iter`` bounds its outer iterations and ``max_iter_in``
        the inner iterations of each, and an outer iteration cut at ``max_iter_in`` counts
        ``max_iter_in + 1`` (ProxSuite's ``info.iter``; the extra one about its own work, the
        residuals and the refactorisation), so a solve may count ``max_iter * (max_iter_in + 1)``
        iterations. The caps keep that within the iterations that fit,
        ``B = floor(0.8 time_left_ms / iteration_time_ms) - _FIXED_ITERATIONS`` (the fixed work
        of the solve counted as iterations; 0.8: a solve's iterations were up to 20 % slower
        than the slowest recent ones): ``max_iter`` is
        ``floor(0.8 time_left_ms / outer_iteration_time_ms)`` (:attr:`iteration_time_ms` until
        an outer iteration is measured), at least 1 and at most ``B / 2``, ``max_iter_in`` is
        ``floor(B / max_iter) - 1``; each never more than its configured cap
        (:attr:`max_iterations`, :attr:`max_inner_iterations`), both caps while nothing is
        measured; ``(0, 0)`` when the time is up or ``B < 2``. The estimates are the slowest
        recent iterations: a solve whose iterations are slower still may overrun by that much.

        ``max_iter`` is at least 1 whenever one inner iteration fits: the time of an outer
        iteration varies tenfold (a cold or badly warm-started solve spends tens of inner
        iterations in each, a warm one one or two), and the estimate is only updated by a solve
        that runs, so a cap of 0 from one slow solve would refuse every later solve whose time
        left is below that estimate (at N = 20 on the UR5, 50 of 51 steps "not run" after a
        first solve of 5 outer iterations in 23 ms).
        """
        if time_left_ms <= 0.0:
            return 0, 0
        inner = self.iteration_time_ms
        if not inner:
            return self.max_iterations, self.max_inner_iterations
        share_ms = _TIME_SHARE * time_left_ms
        budget = math.floor(share_ms / inner) - _FIXED_ITERATIONS
        if budget < 2:
            return 0, 0
        outer = self.outer_iteration_time_ms or inner
        max_iter = max(1, min(_fit(share_ms, outer, self.max_iterations), budget // 2))
        return max_iter, min(self.max_inner_iterations, budget // max_iter - 1)

    def solve(
        self, problem: QPProblem, x0: FloatArray | None = None, *, deadline_s: float | None = None
    ) -> QPResult:
        """Solve ``problem`` (``init`` the first time, then ``update``), warm-started.

        With ``warm_start="primal"`` (default) ProxSuite starts from the primal point ``x0`` (or
        the previous solution) with zero multipliers; with ``"previous_result"`` from the
        previous primal-dual result (``WARM_START_WITH_PREVIOUS_RESULT``; ``x0`` is ignored).
        The previous multipliers mislead ProxSuite when the active set changes between SQP
        iterations (hundreds of iterations instead of a few, docs/performance.md).

        With a deadline, after ``update`` ProxSuite's ``max_iter`` and ``max_iter_in`` are set
        by :meth:`iteration_caps` from the time left; if not one iteration fits, ProxSuite is
        not run (status ``"deadline"``, ``x`` the starting point). Without one, the configured
        caps. Either way the solve's time per iteration updates :attr:`iteration_time_ms`.

        Args:
            problem: The data; its dimensions must match the solver's.
            x0: Primal starting point, shape (n,), for the ``"primal"`` warm start.
            deadline_s: The time by which the solve must end, on :attr:`clock`, s; or None.

        Returns:
            The result (status not checked here: see :meth:`SoftQP.solve`).

        Raises:
            SolverError: If the dimensions do not match or ProxSuite raises.
        """
        if problem.g.shape[0] != self.n_variables or problem.l.shape[0] != self.n_in:
            raise SolverError(
                f"QP dimensions ({problem.n_variables} variables, {problem.n_in} rows) do not "
                f"match the allocated solver ({self.n_variables}, {self.n_in})",
                status="dimension_mismatch",
            )
        qp = self.qp
        start = time.perf_counter()
        try:
            prior = deadline_s is not None and self.iteration_time_ms is None
            setup_start = self.clock() if prior else 0.0
            box = (problem.l_box, problem.u_box) if self.box else ()
            if not self._initialised:
                qp.init(
                    problem.H, problem.g, None, None, problem.C, problem.l, problem.u, *box,
                    mu_in=_MU_IN_INITIAL, rho=_RHO_INITIAL,
                )  # fmt: skip
                self._initialised = True
            else:
                # Warm start the primal-dual point, but restart the proximal parameters: a
                # previous solve may have left mu_in tiny, which made some warm-started solves
                # take 10^4 iterations (docs/performance.md).
                box_update = {"l_box": problem.l_box, "u_box": problem.u_box} if self.box else {}
                qp.update(
                    H=problem.H, g=problem.g, C=problem.C, l=problem.l, u=problem.u,
                    **box_update, mu_in=_MU_IN_INITIAL, rho=_RHO_INITIAL,
                )  # fmt: skip
            if deadline_s is None:
                max_iter, max_iter_in = self.max_iterations, self.max_inner_iterations
            else:
                solve_start = self.clock()
                if prior:
                    # Before the first measurement, the init / update's time as the time per
                    # iteration (one factorisation, about one iteration; more for the cold
                    # init), so that the first solve is bounded too: the UR5's cold start
                    # took 23 ms at N = 20. Replaced, not kept, by the first measurement.
                    self.iteration_time_ms = 1e3 * (solve_start - setup_start) or None
                max_iter, max_iter_in = self.iteration_caps(1e3 * (deadline_s - solve_start))
                if max_iter == 0:
                    self._estimate_not_run(prior)
                    return self._not_run(x0, start)
            settings = qp.settings
            settings.max_iter = max_iter
            settings.max_iter_in = max_iter_in
            if self.warm_start == "primal":
                qp.solve(self._x_previous if x0 is None else x0, None, None)
            else:
                qp.solve()
        except (RuntimeError, ValueError, TypeError) as e:
            raise SolverError(f"ProxSuite failed: {e}", status="exception") from e
        end = time.perf_counter()
        self.n_solves += 1
        results = qp.results
        info = results.info
        iterations = int(info.iter)
        if deadline_s is not None:
            self._measure(1e3 * (self.clock() - solve_start), iterations, int(info.iter_ext))
        x = np.array(results.x)
        self._x_previous[:] = x
        status = _STATUS_NAMES.get(info.status)
        if status is None:  # not one of the named ones: ProxSuite's own name
            status = str(info.status)
        return QPResult(
            x=x,
            z=np.array(results.z[: self.n_in]),
            status=status,
            iterations=iterations,
            solve_time_ms=1e3 * (end - start),
            deadline_hit=status != "solved"
            and (max_iter < self.max_iterations or max_iter_in < self.max_inner_iterations),
            residual=max(float(info.pri_res), float(info.dua_res)),
            primal_residual=float(info.pri_res),
        )

    def _estimate_not_run(self, prior: bool) -> None:
        """The estimates after a solve refused for want of time.

        The estimates are only measured by solves that run, so an estimate that refuses every
        solve would never come down (lock-out): a refused prior is dropped (the next solve takes
        its own, from a cheaper ``update``; the cold ``init``'s was 2.1 ms on the UR5 at N = 20,
        above the whole QP budget), a measured estimate moves down by the weight of a faster
        measurement (:func:`_slowest_recent`), until a solve runs and measures again.
        """
        if prior:
            self.iteration_time_ms = None
            self._measured = False
            return
        keep = 1.0 - _ITERATION_TIME_WEIGHT
        if self.iteration_time_ms is not None:
            self.iteration_time_ms *= keep
        if self.outer_iteration_time_ms is not None:
            self.outer_iteration_time_ms *= keep

    def _measure(self, solve_ms: float, iterations: int, outer_iterations: int) -> None:
        """Update the iteration-time estimates with one solve (ms on :attr:`clock`)."""
        if not self._measured:  # the prior (or nothing) before: replaced
            self.iteration_time_ms = None
            self._measured = iterations > 0
        if iterations > 0:
            self.iteration_time_ms = _slowest_recent(
                self.iteration_time_ms, solve_ms / (iterations + _FIXED_ITERATIONS)
            )
        if outer_iterations > 0:
            self.outer_iteration_time_ms = _slowest_recent(
                self.outer_iteration_time_ms, solve_ms / outer_iterations
            )

    def _not_run(self, x0: FloatArray | None, start: float) -> QPResult:
        """The result of a solve whose deadline left no time for one iteration."""
        x = np.array(self._x_previous if x0 is None or self.warm_start != "primal" else x0)
        return QPResult(
            x=x,
            z=np.zeros(self.n_in),
            status="deadline",
            iterations=0,
            solve_time_ms=1e3 * (time.perf_counter() - start),
            deadline_hit=True,
        )


class ScreenedQPSolver:
    """A dense QP solved on the rows that may bind: a working set, checked and grown (exact).

    Most rows of a long-horizon MPC QP are far from their bounds (the UR5 at N = 20: 758 rows,
    none active at the median step, 122 ever active in 5 s), and ProxSuite's dense work per
    iteration grows with the rows. :meth:`solve` hands ProxSuite only the working set W: the
    rows within ``SCREENING_MARGIN`` (:mod:`vampc.controllers.mpc.screening`) of a bound at the
    starting point (the distance along the unit-norm row, in the units of the variables) and
    the rows active in the previous solve. At the solution x of the QP on W it checks every
    other row; those violated by more than ``eps_abs`` join W (with the rows now within the
    margin at x) and the QP is solved again from x, for up to ``SCREENING_ROUNDS`` rounds, then
    on every row; a round out of its iterations is solved again on every row from its start.
    The first solve (after construction or :meth:`reset`) has no active set to start from and
    takes every row (a cold UR5 at N = 20 from the zero plan: three rounds, 41 ms, against one
    solve on every row). The result is the full QP's: x meets every row to ``eps_abs`` and, the
    rows outside W being inactive at x with zero multipliers, the KKT conditions of the QP on W
    are those of the full QP. The margin decides only how often a QP is solved again, not the
    result.

    The QP on W is solved by one of a few ProxSuite objects of fixed sizes, about ``n_in / 2``,
    ``n_in / 4``, ... (``working_set_capacities``; each allocated at its first use, then
    warm-started), the smallest that holds W, its unused rows ``-INFINITY <= 0 <= INFINITY``; a W
    of more than half the rows is solved on every row by :attr:`full` (the unscreened solver).

    Args:
        full: The solver of every row (its dimensions, settings and clock are the others').

    Attributes:
        full: The solver of every row.
        capacities: Row counts of the smaller solvers, largest first.
        rows_last: Rows ProxSuite was given in the last round of the last solve.
        rounds_last: Rounds of the last solve (1 when W needed no second solve).
        n_solves: Number of solves so far (each of one or more rounds).
    """

    def __init__(self, full: ProxQPSolver) -> None:
        self.full = full
        self.n_variables, self.n_in = full.n_variables, full.n_in
        self._eps_abs = float(full.qp.settings.eps_abs)
        self.capacities = working_set_capacities(self.n_in)
        self._buckets: dict[int, tuple[ProxQPSolver, QPProblem]] = {}
        self._used: dict[int, int] = {}
        self._active = np.zeros(self.n_in, dtype=bool)
        self._x_previous = np.zeros(self.n_variables)
        self._values = np.zeros(self.n_in)
        self._above = np.zeros(self.n_in)
        self.rows_last = 0
        self.rounds_last = 0
        self.n_solves = 0
        self._seeded = False  # an active set from a previous solve (else: every row)

    @property
    def clock(self) -> Callable[[], float]:
        """The clock of the deadlines (the full solver's)."""
        return self.full.clock

    def reset(self) -> None:
        """Drop the warm starts and the previous active set."""
        self.full.reset()
        for solver, _ in self._buckets.values():
            solver.reset()
        self._active[:] = False
        self._seeded = False

    def _bucket(self, n_rows: int) -> tuple[ProxQPSolver, QPProblem] | None:
        """The smallest solver that holds ``n_rows`` rows and its problem, or None (the full)."""
        size = None
        for capacity in self.capacities:
            if capacity < n_rows:
                break
            size = capacity
        if size is None:
            return None
        bucket = self._buckets.get(size)
        if bucket is None:
            full = self.full
            solver = ProxQPSolver(
                self.n_variables, size, eps_abs=self._eps_abs,
                max_iterations=full.max_iterations, warm_start=full.warm_start,
                clock=full.clock, box=full.box,
            )  # fmt: skip
            bucket = self._buckets[size] = (solver, QPProblem.zeros(self.n_variables, size))
            self._used[size] = 0
        return bucket

    def _violation(self, problem: QPProblem, x: FloatArray) -> FloatArray:
        """Each row's violation at x (negative: the distance inside its bounds), a buffer."""
        values = np.matmul(problem.C, x, out=self._values)
        above = np.subtract(values, problem.u, out=self._above)
        return np.maximum(above, np.subtract(problem.l, values, out=values), out=above)

    def solve(
        self, problem: QPProblem, x0: FloatArray | None = None, *, deadline_s: float | None = None
    ) -> QPResult:
        """Solve ``problem`` (every row) on a working set; see the class docstring.

        Args:
            problem: The data, of the full solver's dimensions (its arrays are read, not kept).
            x0: Primal starting point, shape (n,), or None for the previous solution.
            deadline_s: The time by which the solve must end, on :attr:`clock`, s; or None.

        Returns:
            The result on every row: ``z`` is zero outside the last working set, ``iterations``
            and ``solve_time_ms`` add up the rounds, ``primal_residual`` covers every row.
        """
        self.n_solves += 1
        x_start = self._x_previous if x0 is None else x0
        if not self._seeded:  # the first solve: no active set to start from
            return self._every_row(problem, x_start, deadline_s, 0, 0.0, 1)
        eps = self._eps_abs
        working = (self._violation(problem, x_start) > -SCREENING_MARGIN) | self._active
        iterations, elapsed = 0, 0.0  # of the rounds before this one
        round_ = 0
        while True:
            round_ += 1
            rows = np.flatnonzero(working)
            bucket = None if round_ > SCREENING_ROUNDS else self._bucket(rows.shape[0])
            if bucket is None:  # W of more than half the rows, or the rounds are out
                return self._every_row(problem, x_start, deadline_s, iterations, elapsed, round_)
            solver, sub = bucket
            k, size = rows.shape[0], sub.n_in
            sub.H, sub.g, sub.l_box, sub.u_box = problem.H, problem.g, problem.l_box, problem.u_box
            np.take(problem.C, rows, axis=0, out=sub.C[:k])
            np.take(problem.l, rows, out=sub.l[:k])
            np.take(problem.u, rows, out=sub.u[:k])
            used = self._used[size]
            if used > k:  # rows of an earlier, larger W: unused again
                sub.C[k:used] = 0.0
                sub.l[k:used] = -INFINITY
                sub.u[k:used] = INFINITY
            self._used[size] = k
            res = solver.solve(sub, x_start, deadline_s=deadline_s)
            z = np.zeros(self.n_in)
            z[rows] = res.z[:k]
            self.rows_last, self.rounds_last = k, round_
            if res.deadline_hit or not np.isfinite(res.x).all():
                return self._finish(res, z, iterations, elapsed, math.inf)
            if res.status == "max_iter_reached" and not (
                deadline_s is not None and self.clock() >= deadline_s
            ):
                # Out of iterations on W (its ProxSuite object keeps the preconditioner of the
                # working set it was first given): every row from this round's start, as
                # unscreened (the two-link arm at N_c = 20: a 2 ms hard stage out of its cap on
                # 78 rows handed over to an 87 ms elastic QP the full hard stage does not need).
                return self._every_row(
                    problem, x_start, deadline_s, iterations + res.iterations,
                    elapsed + res.solve_time_ms, round_,
                )  # fmt: skip
            violation = self._violation(problem, res.x)
            screened_in = violation > -SCREENING_MARGIN  # before W's own rows are masked
            violation[working] = -math.inf
            worst = float(violation.max())  # of the rows outside W
            if not res.solved or worst <= eps:
                # Solved on every row; or infeasible (so is every row), or out of iterations
                # past the deadline: the caller decides, on every row's residual.
                return self._finish(res, z, iterations, elapsed, max(res.primal_residual, worst))
            if deadline_s is not None and self.clock() >= deadline_s:
                return self._finish(res, z, iterations, elapsed, math.inf, cut=True)
            iterations += res.iterations
            elapsed += res.solve_time_ms
            working |= screened_in
            x_start = res.x

    def _every_row(
        self,
        problem: QPProblem,
        x_start: FloatArray,
        deadline_s: float | None,
        iterations: int,
        elapsed_ms: float,
        round_: int,
    ) -> QPResult:
        """Round ``round_`` on every row (:attr:`full`), after ``iterations`` and ``elapsed_ms``
        of the rounds before it."""
        res = self.full.solve(problem, x_start, deadline_s=deadline_s)
        self.rows_last, self.rounds_last = self.n_in, round_
        return self._finish(res, res.z, iterations, elapsed_ms, res.primal_residual)

    def _finish(
        self,
        res: QPResult,
        z: FloatArray,
        iterations: int,
        elapsed_ms: float,
        primal: float,
        *,
        cut: bool = False,
    ) -> QPResult:
        """The result of the last round on every row (``cut``: the deadline came between two
        rounds); its active rows seed the next solve."""
        self._x_previous[:] = res.x
        np.not_equal(z, 0.0, out=self._active)
        self._seeded = True
        return QPResult(
            x=res.x, z=z, status="deadline" if cut else res.status,
            iterations=iterations + res.iterations, solve_time_ms=elapsed_ms + res.solve_time_ms,
            deadline_hit=cut or res.deadline_hit, residual=res.residual, primal_residual=primal,
        )  # fmt: skip


@dataclass(frozen=True)
class SoftQPResult:
    """Outcome of one :meth:`SoftQP.solve`.

    Attributes:
        u: Solution U, shape (n_u,).
        row_slack: Slack of each row (0 for hard rows and in the hard stage), shape (r,).
        elastic: True if the elastic stage was needed.
        status: Status of the stage that produced ``u``.
        iterations: ProxSuite iterations of both stages.
        solve_time_ms: Wall time of both stages, ms.
        deadline_hit: True if the deadline cut the solve short (status ``"deadline"``): ``u`` is
            then the last iterate of the stage that ran (the starting point if none ran), not
            checked against any row (the caller checks the hard rows).
        elastic_slacks: Slack variables of the elastic QP that gave ``u`` (the selective one's
            few, or one per soft row); 0 without an elastic stage.
    """

    u: FloatArray
    row_slack: FloatArray
    elastic: bool
    status: str
    iterations: int
    solve_time_ms: float
    deadline_hit: bool = False
    elastic_slacks: int = 0


class SoftQP:
    """The SQP's QP with soft rows, solved hard-first then elastic (see module docstring).

    The caller fills :attr:`H` (n_u, n_u), :attr:`g` (n_u,), :attr:`G` (r, n_u),
    :attr:`lower`, :attr:`upper` (r,) (``+-inf`` allowed), :attr:`box_lower`,
    :attr:`box_upper` (n_u,) in place, then calls :meth:`solve`.

    Args:
        n_u: Number of decision variables (without slacks).
        soft: Soft mask of the rows, shape (r,) (constant).
        slack_penalty: rho per unit of slack, in the units of the objective handed in: one
            number for every soft row, or one per row, shape (r,) (the hard rows' entries are
            not used).
        eps_abs: ProxSuite absolute tolerance.
        max_iterations: ProxSuite iteration cap of the elastic stage.
        hard_max_iterations: ProxSuite iteration cap of the hard stage: ProxSuite does not always
            detect an infeasible hard stage, and a feasible one converges in a few iterations
            when warm-started, so a low cap hands over to the elastic stage quickly. A hard
            stage out of its cap with every soft row's multiplier within its penalty (its L1
            solution needs no slack) runs again from its iterate before that, while each run
            reduces its residuals (``_HARD_CONTINUATIONS``, ``_CONTINUATION_PROGRESS``), and
            if it still ends out of iterations with every row met to ``eps_abs`` (ProxSuite's
            primal residual) its iterate is the result (status ``"max_iter_reached"``).
        clock: The clock of the deadline, s (default :data:`DEADLINE_CLOCK`; shared with both
            ProxSuite solvers).
        variables: If given, both stages are solved in the velocity changes ``y`` of
            :class:`~vampc.controllers.mpc.variables.VelocityVariables` (``U = T y``): the
            caller still fills the QP in U, and the results are in U. Default None: in U.
        screening: Solve the hard stage on the rows that may bind (:class:`ScreenedQPSolver`,
            the same solution to ``eps_abs``); default False: on every row.

    Attributes:
        hard: The hard-stage problem data (inspectable): its ``H`` and ``g`` are :attr:`H` and
            :attr:`g` themselves, its rows and bounds the scaled ones of the last solve; with
            :attr:`variables`, the QP in y (``T^T H T``, ``T^T g``, the scaled rows ``G T`` and
            the box's rows ``T`` after them; no box on y).
        variables: The change of variables, or None.
        elastic: The elastic-stage problem data (inspectable).
        hard_solver: ProxSuite solver of the hard stage on every row (allocated once).
        screening: The hard stage's working-set solver (it owns :attr:`hard_solver`), or None.
        hard_stage: The solver the hard stage calls: :attr:`screening`, or :attr:`hard_solver`.
        elastic_solver: ProxSuite solver of the elastic stage (allocated once).
    """

    def __init__(
        self,
        n_u: int,
        soft: BoolArray,
        slack_penalty: float | FloatArray,
        *,
        eps_abs: float = 1e-7,
        max_iterations: int = 1000,
        hard_max_iterations: int = 50,
        clock: Callable[[], float] = DEADLINE_CLOCK,
        variables: VelocityVariables | None = None,
        screening: bool = False,
    ) -> None:
        self.n_u = int(n_u)
        if variables is not None and variables.n_u != self.n_u:
            raise SolverError(f"variables has {variables.n_u} variables, the QP {self.n_u}")
        self.variables = variables
        self._eps_abs = float(eps_abs)
        self.soft = np.asarray(soft, dtype=bool).copy()
        self.n_rows = r = int(self.soft.shape[0])
        self.soft_index = np.flatnonzero(self.soft)
        penalty = np.asarray(slack_penalty, dtype=np.float64)
        if penalty.ndim and penalty.shape != (r,):
            raise SolverError(
                f"slack_penalty must be a number or have shape ({r},), got {penalty.shape}"
            )
        #: rho of each soft row (in the order of ``soft_index``), in the objective's units.
        self.slack_penalty = np.broadcast_to(penalty, (r,))[self.soft_index].copy()
        if not np.all(self.slack_penalty > 0.0) or (penalty.ndim == 0 and not penalty > 0.0):
            raise SolverError(f"slack_penalty must be > 0, got {slack_penalty}")
        self.hard_index = np.flatnonzero(~self.soft)
        n_s = self.n_slacks = int(self.soft_index.shape[0])

        self.H = np.zeros((n_u, n_u))
        self.g = np.zeros(n_u)
        self.G = np.zeros((r, n_u))
        # Lower and upper bounds are the two rows of one array, so that they are scaled and
        # clipped by one call each.
        self._bounds = np.array([np.full(r, -np.inf), np.full(r, np.inf)])
        self.lower, self.upper = self._bounds
        self._box = np.array([np.full(n_u, -np.inf), np.full(n_u, np.inf)])
        self.box_lower, self.box_upper = self._box

        # The rows ProxSuite sees (r_s of them): G and its bounds; in y (variables given) G T
        # and the acceleration box's rows T after them (hard), and no box on y.
        r_s = r if variables is None else r + n_u
        self._solver_hard_index = np.concatenate([self.hard_index, np.arange(r, r_s)])
        hard_bounds, hard_box = np.zeros((2, r_s)), np.zeros((2, n_u))
        self._hard_bounds, self._hard_box = hard_bounds, hard_box
        if variables is None:
            # The hard stage hands ProxSuite the caller's H and g as they are (the same arrays).
            hess, grad = self.H, self.g
            self._solver_rows, self._solver_bounds = self.G, self._bounds
        else:
            hess, grad = np.zeros((n_u, n_u)), np.zeros(n_u)
            self._hess_work = np.zeros((n_u, n_u))
            self._solver_rows = np.zeros((r_s, n_u))
            self._solver_rows[r:] = variables.matrix
            self._solver_bounds = np.zeros((2, r_s))
            hard_box[0], hard_box[1] = -INFINITY, INFINITY
        self.hard = QPProblem(
            hess, grad, np.zeros((r_s, n_u)), hard_bounds[0], hard_bounds[1], *hard_box
        )
        self._hard_rows = _rows(self.hard_index)
        self._solver_hard_rows = _rows(self._solver_hard_index)
        self._soft_rows = _rows(self.soft_index)
        self._soft_multipliers = np.zeros(self.soft_index.shape[0])
        # Elastic rows: hard rows, then each soft row twice (lower side, upper side), written by
        # _write_elastic at each elastic solve; the slacks' own terms are constant.
        n_h = r_s - n_s
        self.elastic = QPProblem.zeros(n_u + n_s, n_h + 2 * n_s)
        e = self.elastic
        e.g[n_u:] = self.slack_penalty
        e.H[n_u:, n_u:] = _SLACK_REGULARISATION * np.eye(n_s)
        e.l_box[n_u:] = 0.0
        e.u_box[n_u:] = INFINITY
        self._elastic_x0 = np.zeros(n_u + n_s)
        self._initial_y = np.zeros(n_u)
        self._inv_norm = np.ones(r_s)
        self._min_row_norm = _MIN_ROW_NORM
        self.clock = clock
        self.hard_solver = ProxQPSolver(
            n_u,
            r_s,
            eps_abs=eps_abs,
            max_iterations=hard_max_iterations if n_s else max_iterations,
            clock=clock,
            box=variables is None,  # in y the box is rows; the elastic stage's slacks keep one
        )
        self.screening = ScreenedQPSolver(self.hard_solver) if screening else None
        self.hard_stage: ProxQPSolver | ScreenedQPSolver = self.screening or self.hard_solver
        self.elastic_solver = ProxQPSolver(
            n_u + n_s, n_h + 2 * n_s, eps_abs=eps_abs, max_iterations=max_iterations, clock=clock
        )
        # Prior of the elastic stage's time per iteration before its first solve: the hard
        # stage's, times the ratio of the squared KKT sizes (dense factorisation updates).
        hard_kkt = (2 if variables is None else 1) * n_u + r_s  # in y no box, its rows in r_s
        elastic_kkt = 2 * (n_u + n_s) + n_h + 2 * n_s
        self._elastic_time_ratio = (elastic_kkt / hard_kkt) ** 2 if hard_kkt else 1.0

    def reset(self) -> None:
        """Drop both warm starts (and the screening's active set)."""
        self.hard_stage.reset()
        self.elastic_solver.reset()

    def solve(
        self,
        *,
        initial_u: FloatArray | None = None,
        force_elastic: bool = False,
        deadline_s: float | None = None,
    ) -> SoftQPResult:
        """Solve the QP held in the attributes.

        With a deadline, each stage's ProxSuite iterations are capped by the time left
        (:meth:`ProxQPSolver.solve`), and the elastic stage does not start once the deadline has
        passed; a stage cut short returns its last iterate with ``deadline_hit`` (no error: the
        caller checks the hard rows and falls back).

        Args:
            initial_u: Primal starting point for U (the SQP's current guess), or None for the
                previous solution. Slacks start at 0.
            force_elastic: Skip the hard stage (testing, or a known-infeasible hard part).
            deadline_s: The time by which the solve must end, on :attr:`clock`, s; or None.

        Returns:
            The solution.

        Raises:
            SolverError: If the elastic stage is primal infeasible (the hard rows and the box
                alone cannot be met) or returns a non-finite solution; ``status`` carries
                ProxSuite's status. Not raised for a solve cut short by the deadline.
        """
        # Unit-norm rows for ProxSuite (module docstring), written straight into the hard
        # problem (the elastic stage reads them there); infinite bounds stay infinite.
        h = self.hard
        variables = self.variables
        rows = self._solver_rows
        initial = initial_u
        if variables is None:
            _finite(self._box, out=self._hard_box)  # h.l_box, h.u_box
            # h.H and h.g are self.H and self.g (no copy).
        else:
            # The QP in y (module docstring of vampc.controllers.mpc.variables): H_y = T^T H T,
            # g_y = T^T g, the rows G T, then the box's rows T (constant), no box on y.
            variables.hessian(self.H, h.H, self._hess_work)
            variables.right_multiply(self.g, out=h.g)
            r = self.n_rows
            variables.right_multiply(self.G, out=rows[:r])
            self._solver_bounds[:, :r] = self._bounds
            self._solver_bounds[:, r:] = self._box
            if initial_u is not None:
                initial = variables.velocities(initial_u, out=self._initial_y)
        inv = self._inv_norm
        np.einsum("ij,ij->i", rows, rows, out=inv)
        np.sqrt(inv, out=inv)
        inv[inv < self._min_row_norm] = 1.0
        np.divide(1.0, inv, out=inv)
        np.multiply(rows, inv[:, None], out=h.C)
        scaled_bounds = np.multiply(self._solver_bounds, inv, out=self._hard_bounds)  # h.l, h.u
        _finite(scaled_bounds, out=scaled_bounds)
        n_u = self.n_u
        iterations = 0
        elapsed = 0.0
        if not force_elastic:
            res = self.hard_stage.solve(h, initial, deadline_s=deadline_s)
            iterations += res.iterations
            elapsed += res.solve_time_ms
            if res.deadline_hit:
                return self._deadline_result(res.x, None, False, iterations, elapsed)
            residual = math.inf
            continued = False
            for _ in range(_HARD_CONTINUATIONS):
                if not (
                    res.status == "max_iter_reached"
                    and self.n_slacks
                    and np.isfinite(res.x).all()
                    and res.residual < _CONTINUATION_PROGRESS * residual
                    and self._multipliers_within_penalty(res.z, inv)
                ):
                    break
                residual = res.residual
                continued = True
                # Out of iterations with every soft row's multiplier within its penalty: the
                # L1 solution needs no slack, only more iterations of this QP: again from its
                # iterate (the Panda at N = 20: 1-24 more outer iterations, 1-5 ms), not the
                # elastic QP (752 variables, 2 s each, and no slack in its solution).
                res = self.hard_stage.solve(h, res.x, deadline_s=deadline_s)
                iterations += res.iterations
                elapsed += res.solve_time_ms
                if res.deadline_hit:
                    return self._deadline_result(res.x, None, False, iterations, elapsed)
            # Multipliers of the original rows: z_r = z_scaled,r / ||G_r||. A continued hard stage
            # still out of iterations whose iterate meets every row to eps_abs (ProxSuite's
            # primal residual) is feasible and short of optimality only: the elastic QP, there
            # to relax soft rows that cannot be met, has nothing to relax and the same Hessian
            # (the 7-joint Panda at N = 20: primal residual 1e-12, dual residual creeping from
            # 3e-5 to 1e-6 at 0.7 per 50 iterations on a Hessian of condition number 5e13; its
            # elastic QP ran 1000-1300 iterations, 6-15 s, to stop unsolved as well).
            feasible = (
                continued
                and res.status == "max_iter_reached"
                and res.primal_residual <= self._eps_abs
            )
            usable = (res.solved or feasible) and bool(np.isfinite(res.x).all())
            if usable and self._multipliers_within_penalty(res.z, inv):
                return SoftQPResult(
                    u=self._u(res.x), row_slack=np.zeros(self.n_rows), elastic=False,
                    status=res.status, iterations=iterations, solve_time_ms=elapsed,
                )  # fmt: skip
            if (
                self.n_slacks
                and usable
                and not (deadline_s is not None and self.clock() >= deadline_s)
            ):
                # Solved, with some soft rows' multipliers above their penalties: the L1
                # solution needs slacks there (and, if anywhere else, where the next rounds find
                # them): a small elastic QP before the full one.
                selective = self._selective_elastic(res, inv, iterations, elapsed, deadline_s)
                if selective is not None:
                    return selective
            if self.n_slacks == 0:
                u = self._u(res.x)
                self._raise_if_failed(res.status, u, "hard", self._hard_violation(u))
                return SoftQPResult(
                    u=u, row_slack=np.zeros(self.n_rows), elastic=False, status=res.status,
                    iterations=iterations, solve_time_ms=elapsed,
                )  # fmt: skip
            if deadline_s is not None and self.clock() >= deadline_s:
                return self._deadline_result(res.x, None, False, iterations, elapsed)
        e = self.elastic
        self._write_elastic(e, self._solver_hard_rows, self._soft_rows, inv)
        x0 = None
        if initial is not None:
            x0 = self._elastic_x0
            x0[:n_u] = initial
        elastic_solver = self.elastic_solver
        if elastic_solver.iteration_time_ms is None:
            hard_time = self.hard_solver.iteration_time_ms
            if hard_time is not None:
                elastic_solver.iteration_time_ms = hard_time * self._elastic_time_ratio
        res = elastic_solver.solve(e, x0, deadline_s=deadline_s)
        iterations += res.iterations
        elapsed += res.solve_time_ms
        if res.deadline_hit:
            return self._deadline_result(res.x[:n_u], res.x[n_u:], True, iterations, elapsed)
        u = self._u(res.x[:n_u])
        self._raise_if_failed(res.status, res.x, "elastic", self._hard_violation(u))
        row_slack = np.zeros(self.n_rows)
        row_slack[self.soft_index] = np.maximum(res.x[n_u:], 0.0)
        return SoftQPResult(
            u=u, row_slack=row_slack, elastic=True, status=res.status,
            iterations=iterations, solve_time_ms=elapsed, elastic_slacks=self.n_slacks,
        )  # fmt: skip

    def _selective_elastic(
        self,
        hard: QPResult,
        inv_norm: FloatArray,
        iterations: int,
        elapsed_ms: float,
        deadline_s: float | None,
    ) -> SoftQPResult | None:
        """The L1 solution from elastic QPs with slacks on a few soft rows, or None.

        Round 1 gives a slack to each soft row whose hard-stage multiplier exceeds its penalty
        (``|z_r| / ||G_r|| > rho_r``) and keeps every other row hard; its solution is the L1
        solution if every soft row without a slack has its multiplier within its penalty (the
        exact-penalty argument of the hard stage, module docstring). Otherwise the rows that
        break it get slacks too, for up to :data:`_SELECTIVE_ROUNDS` rounds. None (the caller
        solves the full elastic QP) when a round is not solved, its iterate is not finite, or
        the rounds run out; a round cut short by the deadline returns its iterate.

        Args:
            hard: The solved hard stage (its iterate warm-starts the first round).
            inv_norm: The solver rows' scale factors ``1 / ||G_r||``.
            iterations: ProxSuite iterations so far (the hard stage's).
            elapsed_ms: ProxSuite time so far, ms.
            deadline_s: The solve's deadline on :attr:`clock`, s, or None.
        """
        h = self.hard
        n_u, r_s = self.n_u, h.n_in
        soft = self.soft_index
        penalty = np.zeros(r_s)
        penalty[soft] = self.slack_penalty
        is_soft = np.zeros(r_s, dtype=bool)
        is_soft[soft] = True
        multiplier = np.abs(hard.z) * inv_norm
        slack_rows = np.flatnonzero(is_soft & (multiplier > penalty))
        x_start = hard.x
        for _ in range(_SELECTIVE_ROUNDS):
            k = slack_rows.shape[0]
            if k == 0 or k >= self.n_slacks:
                return None  # nothing to select, or every row: the full elastic QP
            kept = np.setdiff1d(np.arange(r_s), slack_rows)
            m = kept.shape[0]
            e = QPProblem.zeros(n_u + k, m + 2 * k)
            e.H[n_u:, n_u:] = _SLACK_REGULARISATION * np.eye(k)
            e.g[n_u:] = penalty[slack_rows]
            e.l_box[n_u:], e.u_box[n_u:] = 0.0, INFINITY
            self._write_elastic(e, kept, slack_rows, inv_norm)
            solver = ProxQPSolver(
                n_u + k, m + 2 * k, eps_abs=self._eps_abs,
                max_iterations=self.elastic_solver.max_iterations, clock=self.clock,
            )  # fmt: skip
            x0 = np.concatenate([x_start, np.zeros(k)])
            res = solver.solve(e, x0, deadline_s=deadline_s)
            iterations += res.iterations
            elapsed_ms += res.solve_time_ms
            # The soft rows are the first r of the solver's rows (in y the box's rows after
            # them are hard), so a solver row's index is its row of G.
            row_slack = np.zeros(self.n_rows)
            row_slack[slack_rows] = np.maximum(res.x[n_u:], 0.0)
            if res.deadline_hit:
                return SoftQPResult(
                    u=self._u(res.x[:n_u]), row_slack=row_slack, elastic=True,
                    status="deadline", iterations=iterations, solve_time_ms=elapsed_ms,
                    deadline_hit=True, elastic_slacks=k,
                )  # fmt: skip
            if not (res.solved and np.isfinite(res.x).all()):
                return None
            over = kept[is_soft[kept] & (np.abs(res.z[:m]) * inv_norm[kept] > penalty[kept])]
            if over.shape[0] == 0:
                return SoftQPResult(
                    u=self._u(res.x[:n_u]), row_slack=row_slack, elastic=True,
                    status=res.status, iterations=iterations, solve_time_ms=elapsed_ms,
                    elastic_slacks=k,
                )  # fmt: skip
            slack_rows = np.union1d(slack_rows, over)
            x_start = res.x[:n_u]
        return None

    def _write_elastic(
        self,
        e: QPProblem,
        hard_rows: slice | NDArray[np.intp],
        slack_rows: slice | NDArray[np.intp],
        inv_norm: FloatArray,
    ) -> None:
        """The hard stage's QP with slacks into the elastic problem ``e`` (the full one, or a
        selective one): its H, g and box on the first n_u variables, the rows ``hard_rows`` as
        they are, then each of ``slack_rows`` twice, its lower side then its upper side, with
        the slack's column ``1 / ||G_r||`` so that the slacks keep the rows' units. The slacks'
        own Hessian, penalties and box are the caller's (constant for the full problem)."""
        h, n_u = self.hard, self.n_u
        n_h = e.n_in - 2 * (e.n_variables - n_u)
        k = e.n_variables - n_u
        lo, up = n_h + np.arange(k), n_h + k + np.arange(k)
        cols = n_u + np.arange(k)
        e.H[:n_u, :n_u] = h.H
        e.g[:n_u] = h.g
        e.C[:n_h, :n_u] = h.C[hard_rows]
        e.l[:n_h] = h.l[hard_rows]
        e.u[:n_h] = h.u[hard_rows]
        g_soft = h.C[slack_rows]
        inv_soft = inv_norm[slack_rows]
        e.C[lo, :n_u] = g_soft
        e.C[up, :n_u] = g_soft
        e.C[lo, cols] = inv_soft  # (G U + sigma) / ||G|| >= lower
        e.C[up, cols] = -inv_soft  # (G U - sigma) / ||G|| <= upper
        e.l[lo] = h.l[slack_rows]
        e.u[lo] = INFINITY
        e.l[up] = -INFINITY
        e.u[up] = h.u[slack_rows]
        e.l_box[:n_u] = h.l_box
        e.u_box[:n_u] = h.u_box

    def _deadline_result(
        self,
        u: FloatArray,
        slacks: FloatArray | None,
        elastic: bool,
        iterations: int,
        elapsed_ms: float,
    ) -> SoftQPResult:
        """A solve cut short by the deadline: the last iterate (and its slacks).

        Args:
            u: The iterate in the solver's variables (y with :attr:`variables`, else U).
        """
        row_slack = np.zeros(self.n_rows)
        if slacks is not None:
            row_slack[self.soft_index] = np.maximum(slacks, 0.0)
        return SoftQPResult(
            u=self._u(u), row_slack=row_slack, elastic=elastic, status="deadline",
            iterations=iterations, solve_time_ms=elapsed_ms, deadline_hit=True,
        )  # fmt: skip

    def _u(self, x: FloatArray) -> FloatArray:
        """U from the solver's variables ``x`` (y with :attr:`variables`, else U itself)."""
        return x if self.variables is None else self.variables.accelerations(x)

    def _multipliers_within_penalty(self, z: FloatArray, inv_norm: FloatArray) -> bool:
        """Whether every soft row's multiplier ``|z_r / ||G_r|| |`` is at most its penalty rho_r.

        Args:
            z: The hard stage's multipliers of the scaled rows, shape (r,).
            inv_norm: The rows' scale factors ``1 / ||G_r||``, shape (r,).
        """
        if self.n_slacks == 0:
            return True
        soft = self._soft_rows
        scaled = self._soft_multipliers
        np.multiply(z[soft], inv_norm[soft], out=scaled)
        return bool((np.abs(scaled, out=scaled) <= self.slack_penalty).all())

    def _hard_violation(self, u: FloatArray) -> float:
        """Largest violation of the hard rows and of the box by ``u`` (row and box units)."""
        worst = 0.0
        if self.hard_index.shape[0]:
            rows = self._hard_rows
            g = self.G[rows] @ u
            excess = np.maximum(g - _finite(self.upper[rows]), _finite(self.lower[rows]) - g)
            worst = float(np.max(excess, initial=0.0))
        box = np.maximum(u - self.box_upper, self.box_lower - u)
        return max(worst, float(np.max(box, initial=0.0)))

    @staticmethod
    def _raise_if_failed(status: str, x: FloatArray, stage: str, hard_violation: float) -> None:
        if not np.all(np.isfinite(x)):
            raise SolverError(
                f"the {stage} MPC QP returned a non-finite solution (status {status})",
                status=status,
            )
        if status in ("primal_infeasible", "dual_infeasible") or (
            status != "solved" and hard_violation > HARD_FEASIBILITY_TOL
        ):
            raise SolverError(
                f"the {stage} MPC QP is infeasible (ProxSuite status {status}, hard rows "
                f"violated by {hard_violation:.3g}): the hard constraints (acceleration box, "
                "first-step torque limits) cannot be met",
                status=status,
            )
