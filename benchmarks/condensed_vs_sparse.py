# ruff: noqa: E501 - a measurement script: long table and report lines
"""Condensed or sparse: the MPC's hard-stage QP in both formulations, timed on the same data.

One command (``python benchmarks/condensed_vs_sparse.py``; ``--help`` for the options) writes
``benchmarks/results/condensed_vs_sparse.json`` and ``.md``. For each robot and horizon N:

1. **States.** One closed loop of the shipped scenario (its shipped horizon) is recorded
   (``MPCStep`` hook, as ``vampc bench``); the MPC calls in a time window are kept. Each recorded
   stage is extended to horizon N exactly as the controller builds it (references
   ``s*(t + i dt)`` plus the admittance offset of the call, force bounds ``F*(t + i dt) +
   delta_f`` and at the force sub-steps of the horizon-N programme); the extension reproduces
   the recorded stage at the shipped N (checked, ``stage_extension_max_diff``).
2. **Condensed QP** (vampc today, variables U = (u_0 .. u_{N_c-1})): built through vampc's own
   public pieces of :class:`~vampc.controllers.mpc.sqp.SQPSolver` (its predictor, constraint
   stack and box) with the arithmetic of ``SQPSolver._build_qp`` and of the hard stage of
   :meth:`~vampc.controllers.mpc.qp.SoftQP.solve` (unit-norm rows). It equals
   ``SQPSolver.qp.hard`` after a real ``SQPSolver.solve`` (checked on the first calls of the
   short horizons, ``hard_qp_extraction_max_diff``). Warm start as in the MPC loop: the guess is
   the previous call's hard-stage plan shifted by the elapsed time (``shift_plan``).
3. **Sparse QP** (variables U, q_1 .. q_N, dq_1 .. dq_N): the exact double-integrator equalities
   of Eq. 23 as sparse rows and every inequality row in the state of its own step. The per-state
   Jacobians are recovered exactly from the condensed rows: every row at step i is
   ``a_q S_q,i + a_dq S_dq,i + a_u E_i`` (torque), ``a S_q,i`` (image, force, terminal, joint
   positions), ``a S_dq,i`` (joint velocities) or ``a S_q(tau_k)`` (force sub-steps, which lift
   to ``a q_i + theta a dq_i + theta^2/2 a u_i``), and since every S block is ``c (x) I_n`` the
   coefficients follow from a tiny least-squares per step (residual checked, ``lift_residual``).
   The cost is ``1/2 w sum_i ||J_i q_i + c_i'||^2 + 1/2 r ||U||^2`` (block-diagonal Hessian); the
   acceleration box becomes identity rows (ProxSuite's sparse backend has no box). Rows are
   scaled to unit norm as in the dense QP.
4. **Timing**: ProxSuite time only (``init``/``update`` + ``solve``, warm-started from the guess
   and, for the sparse QP, the predicted states at the guess), fresh solver objects per repeat,
   the fastest of ``--repeats`` per call; the same settings as vampc's hard stage (eps_abs
   1e-6, eps_rel 0, at most 50 iterations, mu_in 1e-2, rho 1e-6, eps_primal_inf 1e-9). Build
   time: the NumPy work each formulation needs from the same per-state blocks (condensing
   products, ``A^T A``, row scaling; or filling the sparse patterns and scipy CSC conversion).
5. **Same solution**: the U parts of both solutions, where both are solved.

The hard stage "fails" (vampc then solves the elastic QP) when ProxSuite does not report it
solved within its 50 iterations or a soft row's multiplier exceeds rho: counted per (robot, N).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from vampc.cli.bench import _StepRecorder, machine_info
from vampc.controllers.mpc.problem import MPCStage, shift_plan
from vampc.controllers.mpc.qp import INFINITY, proxqp
from vampc.controllers.mpc.sqp import SQPSolver
from vampc.controllers.mpc.substeps import force_substep_schedule
from vampc.controllers.mpc.variables import VelocityVariables
from vampc.errors import VampcError
from vampc.scenario.load import load_scenario
from vampc.sim.loop import build_controller, controller_context, simulate

ROBOTS = ("two_link_paper", "ur5_table", "panda_eye_in_hand")
HORIZONS = (5, 10, 20, 40)
OUT = Path(__file__).resolve().parent / "results"

# vampc's hard-stage settings (vampc/controllers/mpc/qp.py, SQPSettings.qp_eps_abs).
EPS_ABS = 1e-6
HARD_MAX_ITER = 50
MU_IN = 1e-2
RHO = 1e-9  # vampc's since the third session (1e-6 in the first run of this script)
EPS_PRIMAL_INF = 1e-9
MIN_ROW_NORM = 1e-12


def finite(x: np.ndarray) -> np.ndarray:
    return np.clip(x, -INFINITY, INFINITY)


# --------------------------------------------------------------------------- stages


#: Opt-in robot: the Panda scenario with all 7 joints (joint 3 unlocked; the shipped scenario
#: locks it, so its MPC sees 6). The closed loop is cut at ``t_end`` (its self-motion drifts).
PANDA_7 = "panda_eye_in_hand_7dof"


def load_robot_scenario(name: str) -> Any:
    """A shipped scenario, or :data:`PANDA_7`."""
    if name != PANDA_7:
        return load_scenario(name)
    import yaml

    from vampc.scenario.load import resolve_scenario, scenario_from_mapping

    path = resolve_scenario("panda_eye_in_hand")
    data = yaml.safe_load(path.read_text())
    data["name"] = PANDA_7
    data["robot"]["active_joints"].insert(2, "panda_joint3")
    data["robot"]["locked_q_rad"].pop("panda_joint3")
    data["initial_state"]["q_rad"].insert(2, 0.0)
    return scenario_from_mapping(data, path)


def record_run(name: str, t_start: float, t_end: float) -> tuple[Any, list[MPCStage]]:
    """The scenario's closed loop (its shipped horizon); the MPC stages with t in [t_start, t_end)."""
    scenario = load_robot_scenario(name)
    ctrl = build_controller(scenario, "proposed")
    rec = _StepRecorder()
    ctrl.on_step = rec
    simulate(scenario, ctrl, duration_s=t_end if name == PANDA_7 else None)
    stages = [s for s, _ in rec.calls if t_start <= s.t_s < t_end]
    return scenario, stages


def extend_stage(stage: MPCStage, ctx: Any, programme: Any, base_dt: float) -> MPCStage:
    """The stage of horizon ``programme.horizon_steps`` at the recorded state (controller rules)."""
    t, dt = stage.t_s, programme.prediction_dt_s
    offset = stage.reference_features_px[0] - ctx.desired_features_at(t + base_dt)
    times = t + dt * np.arange(1, programme.horizon_steps + 1)
    reference = np.array([ctx.desired_features_at(float(ti)) for ti in times]) + offset
    command = ctx.force_command.magnitude_N
    tol = programme.force_tolerance_N
    force_upper = np.array([command(float(ti)) for ti in times]) + tol
    sub = force_substep_schedule(programme).time_s
    force_sub = np.array([command(t + float(tk)) for tk in sub]) + tol
    return replace(
        stage,
        reference_features_px=reference,
        force_upper_N=force_upper,
        force_upper_substeps_N=force_sub,
    )


# --------------------------------------------------------------------------- condensed QP


@dataclass
class CondensedQP:
    """One hard-stage QP (vampc's form) with what the sparse lift needs."""

    H: np.ndarray
    g: np.ndarray
    C: np.ndarray  # scaled rows
    l: np.ndarray  # noqa: E741
    u: np.ndarray
    box_lo: np.ndarray
    box_up: np.ndarray
    x0: np.ndarray
    G: np.ndarray  # unscaled rows
    lower: np.ndarray  # unscaled bounds (finite-clipped)
    upper: np.ndarray
    c_cost: np.ndarray  # cost residual c (A U + c), stacked over steps 1..N
    ds_du: np.ndarray  # (N+1, m, n_u)
    q: np.ndarray
    dq: np.ndarray
    soft: np.ndarray
    inv_norm: np.ndarray


class CondensedBuilder:
    """vampc's hard-stage QP from the solver's public pieces (see module docstring, 2)."""

    def __init__(self, solver: SQPSolver) -> None:
        self.solver = solver
        self.p = solver.predictor
        self.lin = self.p.allocate()
        self.slices = []
        start = 0
        for c in solver.constraints:
            self.slices.append(slice(start, start + c.n_rows))
            start += c.n_rows
        self.r = start
        self.soft = np.concatenate([c.rows.soft for c in solver.constraints])
        prog = solver.programme
        self.scale = 1.0 / (2.0 * (prog.q_x if prog.q_x > 0.0 else prog.q_u))
        self.w = 2.0 * prog.q_x * self.scale
        self.reg = 2.0 * prog.q_u * self.scale
        self.box_lo = solver.qp.box_lower.copy()
        self.box_up = solver.qp.box_upper.copy()

    def build(self, stage: MPCStage, guess: np.ndarray | None) -> CondensedQP:
        s = self.solver
        n_u = s.n_u
        u = np.zeros(n_u) if guess is None else np.asarray(guess, float).reshape(-1).copy()
        np.clip(u, self.box_lo, self.box_up, out=u)
        self.p.set_stage(stage)
        lin = self.p.linearise(u, self.lin)
        G = np.zeros((self.r, n_u))
        val = np.zeros(self.r)
        lo = np.zeros(self.r)
        up = np.zeros(self.r)
        for c, sl in zip(s.constraints, self.slices, strict=True):
            if c.n_rows == 0:
                continue
            rows = c.linearise(lin, stage)
            G[sl], val[sl], lo[sl], up[sl] = rows.jacobian, rows.value, rows.lower, rows.upper
        a = lin.ds_du[1:].reshape(-1, n_u)
        cc = (lin.s[1:] - stage.reference_features_px).reshape(-1) - a @ lin.u_flat
        H = self.w * (a.T @ a) + self.reg * np.eye(n_u)
        g = self.w * (a.T @ cc)
        shift = G @ u - val
        lower, upper = lo + shift, up + shift
        inv = np.sqrt(np.einsum("ij,ij->i", G, G))
        inv[inv < MIN_ROW_NORM] = 1.0
        inv = 1.0 / inv
        return CondensedQP(
            H=H, g=g, C=G * inv[:, None], l=finite(lower * inv), u=finite(upper * inv),
            box_lo=finite(self.box_lo), box_up=finite(self.box_up), x0=u.copy(), G=G,
            lower=finite(lower), upper=finite(upper), c_cost=cc, ds_du=lin.ds_du.copy(),
            q=lin.q.copy(), dq=lin.dq.copy(), soft=self.soft, inv_norm=inv,
        )  # fmt: skip


def check_extraction(solver: SQPSolver, builder: CondensedBuilder, stages: list, n: int) -> float:
    """Max difference between this builder's QP and ``SQPSolver.qp.hard`` after real solves."""
    worst = 0.0
    solver.reset()
    u_prev, t_prev = None, None
    for stage in stages[:n]:
        guess = (
            None
            if u_prev is None
            else shift_plan(u_prev, stage.t_s - t_prev, builder.p.programme.prediction_dt_s)
        )
        qp = builder.build(stage, guess)
        try:
            sol = solver.solve(stage, guess)
            u_prev = sol.u
        except Exception:
            u_prev = None
        h = solver.qp.hard
        for mine, theirs in ((qp.H, h.H), (qp.g, h.g), (qp.C, h.C), (qp.l, h.l), (qp.u, h.u)):
            worst = max(worst, float(np.max(np.abs(mine - theirs) / (1.0 + np.abs(theirs)))))
        t_prev = stage.t_s
    solver.reset()
    return worst


# --------------------------------------------------------------------------- per-state lift


@dataclass
class RowLayout:
    """Step and kind of every row of the condensed stack."""

    step: np.ndarray  # i per row
    kind: np.ndarray  # 0 q, 1 dq, 2 torque (q, dq, u), 3 force sub-step, 4 / 5 one q / dq
    theta: np.ndarray  # sub-step offset, s
    sub_index: np.ndarray  # k per sub-step row (-1 else)
    joint: np.ndarray  # joint per joint-limit row (-1 else)


def row_layout(solver: SQPSolver) -> RowLayout:
    n, n_p = solver.n, solver.programme.horizon_steps
    steps, kinds, thetas, subs, joints = [], [], [], [], []
    for c in solver.constraints:
        r = c.n_rows
        if r == 0:
            continue
        if c.family == "torque":
            steps += list(np.arange(r) // n)
            kinds += [2] * r
        elif c.family in ("image", "depth"):  # step-major rows on q_i (depth: one per point)
            steps += list(1 + np.arange(r) // (r // n_p))
            kinds += [0] * r
        elif c.family == "force":
            steps += list(range(1, n_p + 1))
            kinds += [0] * n_p
            sub = c.substeps
            if sub is not None:
                steps += list(sub.interval)
                kinds += [3] * sub.count
                thetas += [0.0] * n_p + list(sub.offset_s)
                subs += [-1] * n_p + list(range(sub.count))
                joints += [-1] * (n_p + sub.count)
                continue
        elif c.family == "terminal":
            steps += [n_p]
            kinds += [0]
        elif c.family == "joint_position":
            steps += list(1 + np.arange(r) // n)
            kinds += [4] * r
        elif c.family == "joint_velocity":
            steps += list(1 + np.arange(r) // n)
            kinds += [5] * r
        else:
            raise ValueError(f"unknown family {c.family}")
        thetas += [0.0] * r
        subs += [-1] * r
        joints += list(np.arange(r) % n) if c.family.startswith("joint_") else [-1] * r
    return RowLayout(
        np.array(steps), np.array(kinds), np.array(thetas), np.array(subs), np.array(joints)
    )


def _csc_pattern(
    rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    m = sp.coo_matrix(
        (np.arange(1, rows.shape[0] + 1, dtype=float), (rows, cols)), shape=shape
    ).tocsc()
    return m.data.astype(np.int64) - 1, m.indices.copy(), m.indptr.copy()


class SparseLift:
    """The sparse QP of a horizon: pattern built once, values from each condensed QP."""

    def __init__(self, solver: SQPSolver, layout: RowLayout) -> None:
        self.solver = solver
        self.layout = layout
        mats = solver.predictor.matrices
        self.mats = mats
        self.n = n = solver.n
        self.n_p = n_p = solver.programme.horizon_steps
        self.n_c = n_c = solver.programme.control_horizon_steps
        self.dt = solver.programme.prediction_dt_s
        self.n_u = n_u = n_c * n
        self.nx = n_u + 2 * n_p * n
        # Block coefficients c (x) I_n of S_q,i, S_dq,i, E_i, S_q(tau_k) over the N_c blocks.
        self.cq = mats.q_from_u[:, 0, 0::n]  # (N+1, N_c)
        self.cdq = mats.dq_from_u[:, 0, 0::n]
        self.ce = mats.input_selection[:, 0, 0::n]  # (N, N_c)
        self.csub = mats.substep_q_from_u[:, 0, 0::n]
        self.block = np.minimum(np.arange(n_p), n_c - 1)
        self.fam: dict[str, slice] = {}
        start = 0
        for c in solver.constraints:
            self.fam[c.family] = slice(start, start + c.n_rows)
            start += c.n_rows
        sub = force_substep_schedule(solver.programme)
        self.n_sub = sub.count if "force" in self.fam else 0
        self.sub_theta = np.asarray(sub.offset_s, float)
        self.sub_interval = np.asarray(sub.interval)
        self.sub_first = self.sub_interval == 0
        if self.n_sub and np.any(np.diff(self.sub_first.astype(int)) > 0):
            raise ValueError("sub-steps of interval 0 must come first")
        # Lift operators per (step, kind): a = P^T-solve of G_r (N_c x n); coefficient counts.
        self._pinv: dict[tuple[int, int, int], np.ndarray] = {}
        self._build_pattern()
        self._build_equalities()

    # Column offsets of the variables.
    def col_u(self, b: int) -> int:
        return b * self.n

    def col_q(self, i: int) -> int:
        return self.n_u + (i - 1) * self.n

    def col_dq(self, i: int) -> int:
        return self.n_u + self.n_p * self.n + (i - 1) * self.n

    def basis(self, i: int, kind: int, k: int) -> list[np.ndarray]:
        """The block-coefficient vectors the row of (step i, kind) is a combination of."""
        if kind in (0, 4):
            return [self.cq[i]]
        if kind in (1, 5):
            return [self.cdq[i]]
        if kind == 2:
            return [self.ce[i]] if i == 0 else [self.cq[i], self.cdq[i], self.ce[i]]
        return [self.csub[k]]

    def _build_pattern(self) -> None:
        """Row-major structural pattern of the inequality rows (each row: its step's variables)."""
        lay, n = self.layout, self.n
        rows, cols = [], []
        self.row_cols: list[np.ndarray] = []
        for r, (i, kind, _k) in enumerate(zip(lay.step, lay.kind, lay.sub_index, strict=True)):
            i = int(i)
            if kind == 0:
                c = [self.col_q(i) + np.arange(n)]
            elif kind == 1:
                c = [self.col_dq(i) + np.arange(n)]
            elif kind == 4:
                c = [np.array([self.col_q(i) + lay.joint[r]])]
            elif kind == 5:
                c = [np.array([self.col_dq(i) + lay.joint[r]])]
            elif i == 0:
                c = [self.col_u(0) + np.arange(n)]
            else:
                b = int(self.block[i])
                c = [self.col_q(i) + np.arange(n), self.col_dq(i) + np.arange(n),
                     self.col_u(b) + np.arange(n)]  # fmt: skip
            cc = np.concatenate(c)
            self.row_cols.append(cc)
            rows.append(np.full(cc.shape[0], r))
            cols.append(cc)
        # Box rows on U.
        r0 = len(lay.step)
        rows.append(r0 + np.arange(self.n_u))
        cols.append(np.arange(self.n_u))
        self.n_rows = r0 + self.n_u
        self.C_rows = np.concatenate(rows)
        self.C_cols = np.concatenate(cols)
        # Hessian (upper triangle, block-diagonal): U diagonal, then J_i^T J_i per q_i.
        hr, hc = [np.arange(self.n_u)], [np.arange(self.n_u)]
        iu, ju = np.triu_indices(n)
        for i in range(1, self.n_p + 1):
            hr.append(self.col_q(i) + iu)
            hc.append(self.col_q(i) + ju)
        self.H_rows, self.H_cols = np.concatenate(hr), np.concatenate(hc)
        self._iu, self._ju = iu, ju
        # Row-major data order -> CSC order, computed once (the pattern is constant).
        self.C_perm, self.C_indices, self.C_indptr = _csc_pattern(
            self.C_rows, self.C_cols, (self.n_rows, self.nx)
        )
        self.H_perm, self.H_indices, self.H_indptr = _csc_pattern(
            self.H_rows, self.H_cols, (self.nx, self.nx)
        )
        # Groups of rows sharing (step, kind, sub-step) for the vectorised lift.
        groups: dict[tuple[int, int, int], list[int]] = {}
        for r, (i, kind, k) in enumerate(zip(lay.step, lay.kind, lay.sub_index, strict=True)):
            key = (int(i), int(kind), int(k))
            groups.setdefault(key, []).append(r)
        self.groups = {key: np.array(v) for key, v in groups.items()}
        for key in self.groups:
            basis = np.array(self.basis(*key))  # (p, N_c)
            self._pinv[key] = np.linalg.pinv(basis.T)  # (p, N_c)

    def _build_equalities(self) -> None:
        """q_{i+1} - q_i - dt dq_i - dt^2/2 u_i = ..., dq_{i+1} - dq_i - dt u_i = ... (Eq. 23)."""
        n, n_p, dt = self.n, self.n_p, self.dt
        eye = np.arange(n)
        rows, cols, vals = [], [], []
        for i in range(n_p):
            b = int(self.block[i])
            rq, rv = 2 * i * n + eye, (2 * i + 1) * n + eye
            rows += [rq, rq, rv, rv]
            cols += [self.col_q(i + 1) + eye, self.col_u(b) + eye, self.col_dq(i + 1) + eye,
                     self.col_u(b) + eye]  # fmt: skip
            vals += [np.ones(n), np.full(n, -0.5 * dt**2), np.ones(n), np.full(n, -dt)]
            if i > 0:
                rows += [rq, rq, rv]
                cols += [self.col_q(i) + eye, self.col_dq(i) + eye, self.col_dq(i) + eye]
                vals += [-np.ones(n), np.full(n, -dt), -np.ones(n)]
        self.A = sp.csc_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
            shape=(2 * n_p * n, self.nx),
        )
        self.n_eq = 2 * n_p * n

    def lift(self, qp: CondensedQP) -> tuple[list[np.ndarray], float]:
        """Per-row coefficient blocks (each row: a (p, n) array) and the relative lift residual."""
        n, n_c = self.n, self.n_c
        coeffs: list[np.ndarray] = [np.zeros(0)] * len(self.layout.step)
        worst = 0.0
        g3 = qp.G.reshape(-1, n_c, n)
        for key, idx in self.groups.items():
            basis = np.array(self.basis(*key))  # (p, N_c)
            a = np.einsum("pb,rbj->rpj", self._pinv[key], g3[idx])  # (rows, p, n)
            resid = g3[idx] - np.einsum("pb,rpj->rbj", basis, a)
            scale = 1.0 + np.abs(g3[idx]).max()
            worst = max(worst, float(np.abs(resid).max() / scale))
            for t, r in enumerate(idx):
                coeffs[r] = a[t]
        return coeffs, worst

    def state_blocks(self, qp: CondensedQP) -> tuple[list[np.ndarray], np.ndarray, float]:
        """Per-row blocks, feature Jacobians J_i (N, m, n) and the worst lift residual."""
        coeffs, worst = self.lift(qp)
        n, n_c = self.n, self.n_c
        ds = qp.ds_du[1:].reshape(self.n_p, -1, n_c, n)  # (N, m, N_c, n)
        jac = np.einsum(
            "ib,imbj->imj",
            1.0
            / np.maximum(np.einsum("ib,ib->i", self.cq[1:], self.cq[1:]), 1e-300)[:, None]
            * self.cq[1:],
            ds,
        )
        resid = ds - np.einsum("ib,imj->imbj", self.cq[1:], jac)
        worst = max(worst, float(np.abs(resid).max() / (1.0 + np.abs(ds).max())))
        return coeffs, jac, worst

    def family_blocks(
        self, qp: CondensedQP, coeffs: list[np.ndarray], jac: np.ndarray
    ) -> dict[str, Any]:
        """The per-state Jacobians by family (what the predictor computes before condensing)."""
        n, n_p, f = self.n, self.n_p, self.fam
        out: dict[str, Any] = {"jac": jac}
        if "torque" in f:
            t0 = f["torque"].start
            dq = np.zeros((n_p, n, n))
            dv = np.zeros((n_p, n, n))
            mass = np.zeros((n_p, n, n))
            mass[0] = np.stack([coeffs[t0 + j][0] for j in range(n)])
            for i in range(1, n_p):
                a = np.stack([coeffs[t0 + i * n + j] for j in range(n)])  # (n, 3, n)
                dq[i], dv[i], mass[i] = a[:, 0], a[:, 1], a[:, 2]
            out.update(dtau_dq=dq, dtau_dv=dv, mass=mass)
        if "force" in f:
            r0 = f["force"].start
            out["jp"] = np.stack([coeffs[r0 + i][0] for i in range(n_p)])
            out["jp_sub"] = (
                np.stack([coeffs[r0 + n_p + k][0] for k in range(self.n_sub)])
                if self.n_sub
                else np.zeros((0, n))
            )
        out["terminal"] = coeffs[f["terminal"].start][0]
        if "depth" in f:  # dZ/dq of each point at each step, (N k, n)
            out["jz"] = np.stack([coeffs[r][0] for r in range(f["depth"].start, f["depth"].stop)])
        return out

    def build(
        self, qp: CondensedQP, blocks: dict[str, Any], q0: np.ndarray, dq0: np.ndarray
    ) -> dict[str, Any]:
        """The sparse QP's matrices from the per-state blocks (the timed sparse build)."""
        n, n_p, dt, f = self.n, self.n_p, self.dt, self.fam
        qbar = q0 + dt * np.arange(n_p + 1)[:, None] * dq0  # q_i at U = 0
        jac = blocks["jac"]
        parts, offs = [], []
        if "torque" in f:
            dq, dv, mass = blocks["dtau_dq"], blocks["dtau_dv"], blocks["mass"]
            parts += [
                mass[0].reshape(-1),
                np.concatenate([dq[1:], dv[1:], mass[1:]], axis=2).reshape(-1),
            ]
            offs += [
                np.zeros(n),
                (np.einsum("inj,ij->in", dq[1:], qbar[1:n_p]) + dv[1:] @ dq0).reshape(-1),
            ]
        parts.append(jac.reshape(-1))
        offs.append(np.einsum("imj,ij->im", jac, qbar[1:]).reshape(-1))
        if "force" in f:
            jp, js = blocks["jp"], blocks["jp_sub"]
            parts.append(jp.reshape(-1))
            offs.append(np.einsum("ij,ij->i", jp, qbar[1:]))
            if self.n_sub:
                th = self.sub_theta[:, None]
                first = self.sub_first
                parts += [(0.5 * th[first] ** 2 * js[first]).reshape(-1),
                          np.concatenate([js[~first], th[~first] * js[~first], 0.5 * th[~first] ** 2 * js[~first]], axis=1).reshape(-1)]  # fmt: skip
                off = np.einsum("kj,kj->k", js, qbar[self.sub_interval]) + self.sub_theta * (
                    js @ dq0
                )
                off[first] = 0.0
                offs.append(off)
        parts.append(blocks["terminal"])
        offs.append(np.array([blocks["terminal"] @ qbar[n_p]]))
        parts += [np.ones(n_p * n), np.ones(n_p * n)]
        offs += [qbar[1:].reshape(-1), np.tile(dq0, n_p)]
        if "depth" in f:
            jz = blocks["jz"]
            parts.append(jz.reshape(-1))
            offs.append(np.einsum("rj,rj->r", jz, qbar[self.layout.step[f["depth"]]]))
        parts.append(np.ones(self.n_u))
        data = np.concatenate(parts)
        offset = np.concatenate(offs)
        # Unit-norm rows (the dense QP's rule), on the sparse rows.
        norms = np.sqrt(np.bincount(self.C_rows, weights=data * data, minlength=self.n_rows))
        norms[norms < MIN_ROW_NORM] = 1.0
        inv = 1.0 / norms
        C = sp.csc_matrix(
            ((data * inv[self.C_rows])[self.C_perm], self.C_indices, self.C_indptr),
            shape=(self.n_rows, self.nx),
        )
        lo = np.concatenate([qp.lower + offset, qp.box_lo])
        up = np.concatenate([qp.upper + offset, qp.box_up])
        # Cost: 1/2 w ||J_i q_i + c_i - J_i qbar_i||^2 + 1/2 reg ||U||^2 (block diagonal).
        w, reg = self.w, self.reg
        m = jac.shape[1]
        c_i = qp.c_cost.reshape(n_p, m) - np.einsum("imj,ij->im", jac, qbar[1:])
        jtj = np.matmul(jac.transpose(0, 2, 1), jac)
        hvals = np.concatenate([np.full(self.n_u, reg), w * jtj[:, self._iu, self._ju].reshape(-1)])
        H = sp.csc_matrix(
            (hvals[self.H_perm], self.H_indices, self.H_indptr), shape=(self.nx, self.nx)
        )
        g = np.zeros(self.nx)
        g[self.n_u : self.n_u + n_p * n] = (w * np.einsum("imj,im->ij", jac, c_i)).reshape(-1)
        b = np.zeros(self.n_eq)
        b[0:n] = q0 + dt * dq0
        b[n : 2 * n] = dq0
        return {
            "H": H,
            "g": g,
            "A": self.A,
            "b": b,
            "C": C,
            "l": finite(lo * inv),
            "u": finite(up * inv),
        }

    def x0(self, qp: CondensedQP) -> np.ndarray:
        return np.concatenate([qp.x0, qp.q[1:].reshape(-1), qp.dq[1:].reshape(-1)])

    w: float = 1.0
    reg: float = 0.0


def condense(lift: SparseLift, blocks: dict[str, Any], qp: CondensedQP) -> np.ndarray:
    """vampc's condensing work from the per-state blocks (the timed condensed build).

    The batched products of ``Predictor.linearise`` (``J_s S_q``, ``d^T J S_q``, the torque
    derivative ``dtau/dq S_q + dtau/ddq S_dq + M E``), the row stack, ``_build_qp`` (``A^T A``,
    ``A^T c``, the bound shift ``G U``) and the hard stage's unit-norm scaling. Returns the
    scaled rows (checked against the extracted QP).
    """
    mats, n_p, f = lift.mats, lift.n_p, lift.fam
    parts = []
    ds_du = np.matmul(blocks["jac"], mats.q_from_u[1:])
    if "torque" in f:
        dtau = np.matmul(blocks["dtau_dq"], mats.q_from_u[:n_p])
        dtau += blocks["dtau_dv"] @ mats.dq_from_u[:n_p]
        dtau += blocks["mass"] @ mats.input_selection
        parts.append(dtau.reshape(-1, lift.n_u))
    parts.append(ds_du.reshape(-1, lift.n_u))
    if "force" in f:
        parts.append(np.matmul(blocks["jp"][:, None, :], mats.q_from_u[1:]).reshape(-1, lift.n_u))
        if lift.n_sub:
            parts.append(
                np.matmul(blocks["jp_sub"][:, None, :], mats.substep_q_from_u).reshape(-1, lift.n_u)
            )
    parts.append((blocks["terminal"] @ mats.q_from_u[n_p])[None, :])
    parts.append(qp.G[f["joint_position"]])
    parts.append(qp.G[f["joint_velocity"]])
    if "depth" in f:
        steps = lift.layout.step[f["depth"]]
        parts.append(np.einsum("rj,rju->ru", blocks["jz"], mats.q_from_u[steps]))
    G = np.concatenate(parts)
    a = ds_du.reshape(-1, lift.n_u)
    H = np.matmul(a.T, a)
    H *= lift.w
    H += lift.reg * np.eye(lift.n_u)
    g = lift.w * (a.T @ qp.c_cost)
    shift = G @ qp.x0
    inv = np.sqrt(np.einsum("ij,ij->i", G, G))
    inv[inv < MIN_ROW_NORM] = 1.0
    inv = 1.0 / inv
    lo = finite((qp.lower + shift) * inv)
    del g, lo
    return G * inv[:, None]


# --------------------------------------------------------------------------- ProxSuite


def _settings(qp: Any) -> None:
    s = qp.settings
    s.eps_abs = EPS_ABS
    s.eps_rel = 0.0
    s.max_iter = HARD_MAX_ITER
    s.verbose = False
    s.eps_primal_inf = EPS_PRIMAL_INF
    s.initial_guess = proxqp.InitialGuess.WARM_START


def _dense_solve(qp: Any, d: CondensedQP, *, first: bool, box: bool = True) -> None:
    """``init`` (first call) or ``update``, then a primal warm-started ``solve`` of ``d`` (with
    its box, or without one: the QP in the velocity changes)."""
    bounds = (d.box_lo, d.box_up) if box else ()
    if first:
        qp.init(d.H, d.g, None, None, d.C, d.l, d.u, *bounds, mu_in=MU_IN, rho=RHO)
    else:
        boxes = {"l_box": d.box_lo, "u_box": d.box_up} if box else {}
        qp.update(H=d.H, g=d.g, C=d.C, l=d.l, u=d.u, **boxes, mu_in=MU_IN, rho=RHO)
    qp.solve(d.x0, None, None)


def time_dense(
    qps: list[CondensedQP], *, box: bool = True
) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """ProxSuite time of a sequence of dense QPs (``box=False``: in the velocity changes)."""
    n_u, r = qps[0].H.shape[0], qps[0].C.shape[0]
    qp = proxqp.dense.QP(n_u, 0, r, box, dense_backend=proxqp.dense.DenseBackend.PrimalDualLDLT)
    _settings(qp)
    times, out = [], []
    for k, d in enumerate(qps):
        t0 = time.perf_counter()
        _dense_solve(qp, d, first=k == 0, box=box)
        times.append(time.perf_counter() - t0)
        res = qp.results
        out.append(
            {
                "x": np.array(res.x),
                "z": np.array(res.z[:r]),
                "status": res.info.status,
                "iter": res.info.iter,
            }
        )
    return 1e3 * np.array(times), out


def velocity_qp(d: CondensedQP, var: VelocityVariables) -> tuple[CondensedQP, float]:
    """The same hard-stage QP in the velocity changes (``SoftQP`` with ``VelocityVariables``):
    ``T^T H T``, ``T^T g``, the rows ``G T`` and the box's rows ``T``, unit-norm; and its
    transformation time, ms (what ``SoftQP`` adds to the QP in U)."""
    t0 = time.perf_counter()
    n_u = d.H.shape[0]
    h, work = np.empty_like(d.H), np.empty_like(d.H)
    var.hessian(d.H, h, work)
    rows = np.vstack([var.right_multiply(d.G), var.matrix])
    lower = np.concatenate([d.lower, d.box_lo])
    upper = np.concatenate([d.upper, d.box_up])
    inv = np.sqrt(np.einsum("ij,ij->i", rows, rows))
    inv[inv < MIN_ROW_NORM] = 1.0
    inv = 1.0 / inv
    y = replace(
        d, H=h, g=var.right_multiply(d.g), C=rows * inv[:, None], l=finite(lower * inv),
        u=finite(upper * inv), box_lo=np.full(n_u, -INFINITY), box_up=np.full(n_u, INFINITY),
        x0=var.velocities(d.x0), inv_norm=inv,
    )  # fmt: skip
    return y, 1e3 * (time.perf_counter() - t0)


def time_sparse(
    lift: SparseLift, data: list[dict[str, Any]], x0s: list[np.ndarray]
) -> tuple[np.ndarray, list[dict[str, Any]]]:
    qp = proxqp.sparse.QP(lift.nx, lift.n_eq, lift.n_rows)
    _settings(qp)
    times, out = [], []
    for k, d in enumerate(data):
        t0 = time.perf_counter()
        if k == 0:
            qp.init(d["H"], d["g"], d["A"], d["b"], d["C"], d["l"], d["u"], mu_in=MU_IN, rho=RHO)
        else:
            qp.update(
                H=d["H"], g=d["g"], b=d["b"], C=d["C"], l=d["l"], u=d["u"], mu_in=MU_IN, rho=RHO
            )
        qp.solve(x0s[k], None, None)
        times.append(time.perf_counter() - t0)
        res = qp.results
        out.append({"x": np.array(res.x), "status": res.info.status, "iter": res.info.iter})
    return 1e3 * np.array(times), out


# --------------------------------------------------------------------------- driver


def stats(x: np.ndarray) -> dict[str, float]:
    return {
        "median": float(np.median(x)),
        "p95": float(np.percentile(x, 95)),
        "max": float(np.max(x)),
    }


def _dense_forms(
    solver: SQPSolver, builder: CondensedBuilder, prog: Any, qps: list[CondensedQP], repeats: int
) -> dict[str, Any]:
    """The condensed QPs in U and in the velocity changes: times, iterations, hard-stage fails."""
    var = VelocityVariables(solver.n, prog.control_horizon_steps, prog.prediction_dt_s)
    qps_y, build_y = [], np.full(len(qps), np.inf)
    for k, d in enumerate(qps):
        for _ in range(repeats):
            dy, ms = velocity_qp(d, var)
            build_y[k] = min(build_y[k], ms)
        qps_y.append(dy)
    t_dense = np.full(len(qps), np.inf)
    t_vel = np.full(len(qps), np.inf)
    for _ in range(repeats):  # interleaved, the same conditions
        td, out_d = time_dense(qps)
        tv, out_v = time_dense(qps_y, box=False)
        t_dense = np.minimum(t_dense, td)
        t_vel = np.minimum(t_vel, tv)
    solved = proxqp.PROXQP_SOLVED
    soft, r, rho = builder.soft, builder.r, solver.programme.slack_penalty * builder.scale

    def fails(data: list[CondensedQP], outs: list[dict[str, Any]]) -> int:
        # not solved within the cap, or a soft row's multiplier above rho: the elastic QP
        return sum(
            o["status"] != solved
            or (soft.any() and np.max(np.abs(o["z"][:r][soft] * d.inv_norm[:r][soft])) > rho)
            for d, o in zip(data, outs, strict=True)
        )

    du_v = [
        float(np.abs(var.accelerations(ov["x"]) - od["x"]).max())
        for ov, od in zip(out_v, out_d, strict=True)
        if ov["status"] == solved and od["status"] == solved
    ]
    n_u = solver.n_u
    return {
        "condensed": {
            "variables": n_u,
            "rows": r,
            "box": n_u,
            "nnz": int(n_u * (n_u + 1) // 2 + np.count_nonzero(qps[-1].C)),
            "nnz_dense_storage": int(n_u**2 + r * n_u),
            "qp_ms": stats(t_dense),
            "iterations_median": float(np.median([o["iter"] for o in out_d])),
            "not_solved": int(sum(o["status"] != solved for o in out_d)),
            "hard_stage_fails": int(fails(qps, out_d)),
        },
        "velocity": {
            "variables": n_u,
            "rows": r + n_u,
            "qp_ms": stats(t_vel),
            "build_ms": stats(build_y),
            "iterations_median": float(np.median([o["iter"] for o in out_v])),
            "not_solved": int(sum(o["status"] != solved for o in out_v)),
            "hard_stage_fails": int(fails(qps_y, out_v)),
            "U_max_abs_diff_to_condensed_rad_s2": max(du_v, default=float("nan")),
        },
        "_out_condensed": out_d,
    }


def run_case(
    scenario: Any, stages: list[MPCStage], n_steps: int, repeats: int, check: bool
) -> dict[str, Any]:
    ctx = controller_context(scenario)
    base = build_controller(scenario, "proposed")
    base_dt = base.programme.prediction_dt_s
    ctrl = build_controller(
        scenario,
        "proposed",
        params={"horizon_steps": n_steps, "control_horizon_steps": n_steps - 1},
    )
    prog = ctrl.programme
    solver = SQPSolver(ctx, prog, ctrl.params.sqp)
    builder = CondensedBuilder(solver)
    try:
        layout: RowLayout | None = row_layout(solver)
    except ValueError:  # a family the sparse lift does not know (the depth rows): dense forms only
        layout = None
    ext = [extend_stage(s, ctx, prog, base_dt) for s in stages]
    result: dict[str, Any] = {
        "N": n_steps,
        "N_c": prog.control_horizon_steps,
        "n": solver.n,
        "m": solver.m,
        "calls": len(ext),
    }
    if check:
        result["hard_qp_extraction_max_diff"] = check_extraction(solver, builder, ext, 10)

    # The MPC-loop sequence of condensed QPs (warm start: previous hard plan, shifted).
    qps: list[CondensedQP] = []
    u_prev, t_prev = None, None
    dense = proxqp.dense.QP(
        solver.n_u, 0, builder.r, True, dense_backend=proxqp.dense.DenseBackend.PrimalDualLDLT
    )
    _settings(dense)
    for k, stage in enumerate(ext):
        guess = (
            None if u_prev is None else shift_plan(u_prev, stage.t_s - t_prev, prog.prediction_dt_s)
        )
        d = builder.build(stage, guess)
        _dense_solve(dense, d, first=k == 0)
        u_prev = np.array(dense.results.x).reshape(prog.control_horizon_steps, solver.n)
        t_prev = stage.t_s
        qps.append(d)

    result.update(_dense_forms(solver, builder, prog, qps, repeats))
    if layout is None:
        result.pop("_out_condensed")
        nan = float("nan")
        result["condensed"]["build_ms"] = {"median": nan, "p95": nan, "max": nan}
        result["sparse"] = None
        return result
    lift = SparseLift(solver, layout)
    lift.w, lift.reg = builder.w, builder.reg

    # Per-state blocks, the sparse QPs and the build times.
    sparse_data, x0s = [], []
    lift_resid = 0.0
    build_c = np.full(len(qps), np.inf)
    build_s = np.full(len(qps), np.inf)
    cond_check = 0.0
    for k, (d, stage) in enumerate(zip(qps, ext, strict=True)):
        coeffs, jac, resid = lift.state_blocks(d)
        blocks = lift.family_blocks(d, coeffs, jac)
        lift_resid = max(lift_resid, resid)
        for _ in range(repeats):
            t0 = time.perf_counter()
            cs = condense(lift, blocks, d)
            t1 = time.perf_counter()
            sd = lift.build(d, blocks, stage.q0, stage.dq0)
            t2 = time.perf_counter()
            build_c[k] = min(build_c[k], 1e3 * (t1 - t0))
            build_s[k] = min(build_s[k], 1e3 * (t2 - t1))
        cond_check = max(cond_check, float(np.abs(cs - d.C).max()))
        sparse_data.append(sd)
        x0s.append(lift.x0(d))

    t_sparse = np.full(len(qps), np.inf)
    for _ in range(repeats):
        ts, out_s = time_sparse(lift, sparse_data, x0s)
        t_sparse = np.minimum(t_sparse, ts)
    out_d = result.pop("_out_condensed")
    solved = proxqp.PROXQP_SOLVED
    both = [
        k for k in range(len(qps)) if out_d[k]["status"] == solved and out_s[k]["status"] == solved
    ]
    du = [float(np.abs(out_s[k]["x"][: solver.n_u] - out_d[k]["x"]).max()) for k in both]
    u_scale = [float(np.abs(out_d[k]["x"]).max()) for k in both]
    # Same solution: the condensed objective and rows at both U (tolerance eps_abs), and both
    # formulations re-solved cold to 1e-10 on a few calls (the U difference then shrinks).
    gap, viol = [], []
    for k in both:
        d, xs, xd = qps[k], out_s[k]["x"][: solver.n_u], out_d[k]["x"]
        fs, fd = 0.5 * xs @ d.H @ xs + d.g @ xs, 0.5 * xd @ d.H @ xd + d.g @ xd
        gap.append(abs(fs - fd) / (1.0 + abs(fd)))
        cx = d.C @ xs
        viol.append(float(np.max(np.maximum(cx - d.u, d.l - cx), initial=0.0)))
    tight = []
    for k in both[:: max(1, len(both) // 5)][:5]:
        d = qps[k]
        qd = proxqp.dense.QP(
            solver.n_u, 0, builder.r, True, dense_backend=proxqp.dense.DenseBackend.PrimalDualLDLT
        )
        qs = proxqp.sparse.QP(lift.nx, lift.n_eq, lift.n_rows)
        for q in (qd, qs):
            q.settings.eps_abs, q.settings.eps_rel, q.settings.max_iter = 1e-10, 0.0, 100000
            q.settings.verbose = False
        qd.init(d.H, d.g, None, None, d.C, d.l, d.u, d.box_lo, d.box_up)
        qd.solve()
        e = sparse_data[k]
        qs.init(e["H"], e["g"], e["A"], e["b"], e["C"], e["l"], e["u"])
        qs.solve()
        if qd.results.info.status == solved and qs.results.info.status == solved:
            tight.append(
                float(np.abs(np.array(qs.results.x)[: solver.n_u] - np.array(qd.results.x)).max())
            )
    sd0 = sparse_data[0]
    result["condensed"]["build_ms"] = stats(build_c)
    result.update(
        {
            "sparse": {
                "variables": lift.nx,
                "rows": lift.n_rows,
                "equalities": lift.n_eq,
                "nnz": int(sd0["H"].nnz + sd0["A"].nnz + sd0["C"].nnz),
                "qp_ms": stats(t_sparse),
                "build_ms": stats(build_s),
                "iterations_median": float(np.median([o["iter"] for o in out_s])),
                "not_solved": int(sum(o["status"] != solved for o in out_s)),
            },
            "both_solved": len(both),
            "solution_max_abs_diff_rad_s2": max(du, default=float("nan")),
            "solution_median_abs_diff_rad_s2": float(np.median(du)) if du else float("nan"),
            "solution_max_abs_rad_s2": max(u_scale, default=float("nan")),
            "objective_max_rel_gap": max(gap, default=float("nan")),
            "sparse_U_max_condensed_row_violation": max(viol, default=float("nan")),
            "tight_tolerance_U_max_abs_diff_rad_s2": max(tight, default=float("nan")),
            "tight_tolerance_calls": len(tight),
            "lift_residual": lift_resid,
            "condensed_rebuild_max_diff": cond_check,
        }
    )
    return result


def fit_law(points: list[tuple[float, float]]) -> tuple[float, float]:
    """Least-squares fit of log t = log a + b log x: returns (a, b)."""
    x = np.log([p[0] for p in points])
    y = np.log([p[1] for p in points])
    b, loga = np.polyfit(x, y, 1)
    return float(math.exp(loga)), float(b)


def _fit_sparse(cases: list[dict[str, Any]], value: Any) -> tuple[float, float, float]:
    """log t = log c + e log N + d log n (least squares): (c, e, d)."""
    x = np.array([[1.0, math.log(c["N"]), math.log(c["n"])] for c in cases])
    y = np.log([value(c) for c in cases])
    (logc, e, d), *_ = np.linalg.lstsq(x, y, rcond=None)
    return float(math.exp(logc)), float(e), float(d)


def scaling_laws(all_cases: list[dict[str, Any]]) -> dict[str, Any]:
    """Fits of the median ProxSuite time: condensed a (N_c n)^b, sparse c N^e n^d; crossovers.

    Three fits each: the time per QP over all cases (capped QPs included, as vampc's hard stage
    runs them), the time per QP over the cases whose hard stage never fails, and the time per
    ProxSuite iteration (median time / median iterations), the formulation's own cost; over the
    cases with a sparse QP. ``dense_all_cases``: the condensed QP in U and in y over every case.
    """
    dense: dict[str, Any] = {"cases": len(all_cases)}
    for key in ("condensed", "velocity"):
        points = [(c["N_c"] * c["n"], c[key]["qp_ms"]["median"]) for c in all_cases if key in c]
        a, b = fit_law(points) if len(points) >= 2 else (float("nan"), float("nan"))
        dense[key] = {"a_ms": a, "b": b, "form": "t = a (N_c n)^b"}
    cases = [c for c in all_cases if c.get("sparse")]
    if len(cases) < 2:
        return {"dense_all_cases": dense, "first_measured_N_sparse_faster": {}}

    def per_it(key: str) -> Any:
        return lambda c: c[key]["qp_ms"]["median"] / max(c[key]["iterations_median"], 1.0)

    ok = [c for c in cases if c["condensed"]["hard_stage_fails"] == 0] or cases
    laws: dict[str, Any] = {}
    for label, subset, cond, spar in (
        (
            "per_qp_all",
            cases,
            lambda c: c["condensed"]["qp_ms"]["median"],
            lambda c: c["sparse"]["qp_ms"]["median"],
        ),
        (
            "per_qp_solved",
            ok,
            lambda c: c["condensed"]["qp_ms"]["median"],
            lambda c: c["sparse"]["qp_ms"]["median"],
        ),
        ("per_iteration", cases, per_it("condensed"), per_it("sparse")),
    ):
        a, b = fit_law([(c["N_c"] * c["n"], cond(c)) for c in subset])
        cs, e, d = _fit_sparse(subset, spar)
        vel_key = {"per_qp_all": "qp", "per_qp_solved": "qp", "per_iteration": "it"}[label]
        with_v = [c for c in subset if "velocity" in c]
        av = bv = float("nan")
        if len(with_v) >= 2:
            av, bv = fit_law(
                [
                    (
                        c["N_c"] * c["n"],
                        c["velocity"]["qp_ms"]["median"]
                        / (
                            max(c["velocity"]["iterations_median"], 1.0) if vel_key == "it" else 1.0
                        ),
                    )
                    for c in with_v
                ]
            )
        laws[label] = {
            "cases": len(subset),
            "velocity": {"a_ms": av, "b": bv, "form": "t = a (N_c n)^b"},
            "condensed": {"a_ms": a, "b": b, "form": "t = a (N_c n)^b"},
            "sparse": {"c_ms": cs, "e": e, "d": d, "form": "t = c N^e n^d"},
            "crossover_N": {},
        }
        for robot in dict.fromkeys(c["robot"] for c in cases):
            n = next(c["n"] for c in cases if c["robot"] == robot)

            def diff(
                nn: float,
                n: int = n,
                a: float = a,
                b: float = b,
                cs: float = cs,
                e: float = e,
                d: float = d,
            ) -> float:
                return (
                    math.log(a)
                    + b * math.log(max(nn - 1.0, 1e-9) * n)
                    - (math.log(cs) + e * math.log(nn) + d * math.log(n))
                )

            lo, hi = 2.0, 1000.0
            fitted = None
            if diff(lo) < 0.0 < diff(hi):
                for _ in range(80):
                    mid = 0.5 * (lo + hi)
                    lo, hi = (mid, hi) if diff(mid) < 0.0 else (lo, mid)
                fitted = 0.5 * (lo + hi)
            laws[label]["crossover_N"][robot] = fitted
    measured = {}
    for robot in dict.fromkeys(c["robot"] for c in cases):
        rc = sorted((c for c in cases if c["robot"] == robot), key=lambda c: c["N"])
        measured[robot] = next(
            (
                c["N"]
                for c in rc
                if c["sparse"]["qp_ms"]["median"] < c["condensed"]["qp_ms"]["median"]
            ),
            None,
        )
    laws["first_measured_N_sparse_faster"] = measured
    laws["dense_all_cases"] = dense
    return laws


def write_markdown(out: dict[str, Any], path: Path) -> None:
    """The table and the laws as Markdown."""
    m = out["machine"]
    lines = [
        "# Condensed vs sparse MPC QP (hard stage), ProxSuite time",
        "",
        f"`python benchmarks/condensed_vs_sparse.py {' '.join(out['argv'])}`; machine: {m['cpu']}, "
        f"{m['logical_cpus']} CPUs, load {m['load_average_1_5_15min']}, ProxSuite {m['proxsuite']} "
        f"({m['proxsuite_module']}); {out['settings']['repeats']} repeats (fastest per call), MPC calls "
        f"in t = [{out['settings']['t_start']}, {out['settings']['t_end']}) s; wall {out['wall_s']:.0f} s.",
        "",
        "| robot | n | N | N_c | condensed vars x rows (nnz) | median / p95 ms | build ms | fails | "
        "in y: rows | median / p95 ms | transform ms | fails | iterations U / y | "
        "sparse vars x rows + eq (nnz) | median / p95 ms | build ms | not solved | dU tight |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in out["cases"]:
        d, s = c["condensed"], c["sparse"]
        v = c.get("velocity")
        sparse = (
            f"{s['variables']} x {s['rows']} + {s['equalities']} ({s['nnz']}) | "
            f"{s['qp_ms']['median']:.3f} / {s['qp_ms']['p95']:.3f} | {s['build_ms']['median']:.3f} | "
            f"{s['not_solved']}/{c['calls']} | {c['tight_tolerance_U_max_abs_diff_rad_s2']:.1g}"
            if s
            else "not lifted (depth rows) | | | |"
        )
        vel = (
            f"{v['rows']} | {v['qp_ms']['median']:.3f} / {v['qp_ms']['p95']:.3f} | "
            f"{v['build_ms']['median']:.3f} | {v['hard_stage_fails']}/{c['calls']} | "
            f"{d['iterations_median']:.0f} / {v['iterations_median']:.0f}"
            if v
            else "| | | |"
        )
        lines.append(
            f"| {c['robot']} | {c['n']} | {c['N']} | {c['N_c']} | {d['variables']} x {d['rows']} ({d['nnz']}) | "
            f"{d['qp_ms']['median']:.3f} / {d['qp_ms']['p95']:.3f} | {d['build_ms']['median']:.3f} | "
            f"{d['hard_stage_fails']}/{c['calls']} | {vel} | {sparse} |"
        )
    for x in out.get("not_measured", []):
        lines.append(
            f"| {x['robot']} | | {x['N']} | | not measured: {x['error'][:80]} | | | | | | | | |"
        )
    law = out["laws"]
    lines += [
        "",
        "| fit | cases | condensed | in y | sparse | crossover N per robot (condensed, sparse) |",
        "|---|---|---|---|---|---|",
    ]
    dense = law["dense_all_cases"]
    lines.append(
        f"| dense_all_cases | {dense['cases']} | {dense['condensed']['a_ms']:.3g} ms (N_c n)^"
        f"{dense['condensed']['b']:.2f} | {dense['velocity']['a_ms']:.3g} ms (N_c n)^"
        f"{dense['velocity']['b']:.2f} | | |"
    )
    for label in ("per_qp_all", "per_qp_solved", "per_iteration"):
        if label not in law:
            continue
        f = law[label]
        lc, ls = f["condensed"], f["sparse"]
        lv = f.get("velocity", {"a_ms": float("nan"), "b": float("nan")})
        cross = ", ".join(
            f"{r}: {'-' if x is None else f'{x:.0f}'}" for r, x in f["crossover_N"].items()
        )
        lines.append(
            f"| {label} | {f['cases']} | {lc['a_ms']:.3g} ms (N_c n)^{lc['b']:.2f} | "
            f"{lv['a_ms']:.3g} ms (N_c n)^{lv['b']:.2f} | "
            f"{ls['c_ms']:.3g} ms N^{ls['e']:.2f} n^{ls['d']:.2f} | {cross} |"
        )
    lines += [
        "",
        "First measured N with the sparse QP faster (median): "
        + ", ".join(f"{r}: {x}" for r, x in law["first_measured_N_sparse_faster"].items()),
    ]
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", nargs="*", default=list(ROBOTS), help=f"scenarios (and {PANDA_7})")
    ap.add_argument("--horizons", nargs="*", type=int, default=list(HORIZONS))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--t-start", type=float, default=2.0, help="window of MPC calls, s")
    ap.add_argument("--t-end", type=float, default=3.0)
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--from-json", type=Path, help="only redo the laws and the .md of this JSON")
    args = ap.parse_args()
    if args.from_json is not None:
        out = json.loads(args.from_json.read_text())
        out.setdefault("argv", sys.argv[1:])
        out["laws"] = scaling_laws(out["cases"])
        args.from_json.write_text(json.dumps(out, indent=1, default=float))
        write_markdown(out, args.from_json.with_suffix(".md"))
        return
    t_all = time.perf_counter()
    cases: list[dict[str, Any]] = []
    failed: list[dict[str, Any]] = []
    for name in args.robots:
        scenario, stages = record_run(name, args.t_start, args.t_end)
        ctx = controller_context(scenario)
        base = build_controller(scenario, "proposed")
        ext_check = max(
            float(
                np.max(
                    np.abs(
                        extend_stage(
                            s, ctx, base.programme, base.programme.prediction_dt_s
                        ).reference_features_px
                        - s.reference_features_px
                    )
                )
            )
            for s in stages
        )
        for n_steps in args.horizons:
            t0 = time.perf_counter()
            try:
                res = run_case(scenario, stages, n_steps, args.repeats, check=n_steps <= 10)
            except VampcError as e:  # e.g. predicted points behind the camera at this horizon
                failed.append({"robot": name, "N": n_steps, "error": str(e)[:300]})
                print(f"{name} N={n_steps}: not measured ({str(e)[:120]})", flush=True)
                continue
            res["robot"] = name
            res["stage_extension_max_diff"] = ext_check
            res["wall_s"] = time.perf_counter() - t0
            cases.append(res)
            c, s, v = res["condensed"], res["sparse"], res["velocity"]
            head = (
                f"{name} n={res['n']} N={n_steps}: condensed {c['variables']}x{c['rows']} "
                f"{c['qp_ms']['median']:.3f}/{c['qp_ms']['p95']:.3f} ms (fails {c['hard_stage_fails']}) | "
                f"in y {v['qp_ms']['median']:.3f}/{v['qp_ms']['p95']:.3f} ms (fails {v['hard_stage_fails']}, "
                f"dU {v['U_max_abs_diff_to_condensed_rad_s2']:.2g})"
            )
            if s is None:
                print(f"{head} | sparse: not lifted ({res['wall_s']:.1f} s)", flush=True)
                continue
            print(
                f"{head} | "
                f"sparse {s['variables']}x{s['rows']}+{s['equalities']} {s['qp_ms']['median']:.3f}/{s['qp_ms']['p95']:.3f} ms "
                f"| du {res['solution_max_abs_diff_rad_s2']:.2g} gap {res['objective_max_rel_gap']:.1g} "
                f"tight du {res['tight_tolerance_U_max_abs_diff_rad_s2']:.1g} lift {res['lift_residual']:.1g} "
                f"({res['wall_s']:.1f} s)",
                flush=True,
            )
    out = {
        "machine": machine_info(),
        "argv": sys.argv[1:],
        "settings": vars(args) | {"out": str(args.out)},
        "cases": cases,
        "not_measured": failed,
        "laws": scaling_laws(cases),
        "wall_s": time.perf_counter() - t_all,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "condensed_vs_sparse.json").write_text(json.dumps(out, indent=1, default=float))
    write_markdown(out, args.out / "condensed_vs_sparse.md")


if __name__ == "__main__":
    main()
