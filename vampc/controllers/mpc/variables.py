"""The QP's decision variables: the accelerations U, or the velocity changes they make.

Not in the paper. The programme (Eq. 21-28) is posed in ``U = (u_0, ..., u_{N_c-1})``, rad/s^2.
Through the condensed prediction (Eq. 23) every image, force and terminal row and the
feature cost see U only through ``q_i = q0 + i dt dq0 + S_q,i U``, whose entries
``dt^2 (i - j - 1/2)`` grow along the horizon: at long horizons the QP's Hessian in U is badly
conditioned (condition number 1e13-6e13 on the 7-joint Panda at N = 20, 93 of its 133
eigenvalues below 1e-6 of the largest) and the rows of consecutive steps nearly parallel, and
ProxSuite needs hundreds to thousands of iterations.

:class:`VelocityVariables` is the constant change of variables ``U = T y`` to the velocity
changes ``y = (v_1, ..., v_{N_c})``, ``v_k = dq_k - dq0 = dt sum_{j<k} u_j`` (rad/s; Eq. 23, the
second row), so that ``u_j = (v_{j+1} - v_j) / dt`` with ``v_0 = 0``: T is block bidiagonal
(``1/dt`` on the diagonal, ``-1/dt`` below it, times the n x n identity) and products with it
are differences of neighbouring blocks, never a dense product. The QP in y has the same
solution (``U = T y``) and the same row values; the acceleration box becomes the rows
``box_lower <= T y <= box_upper``. The positions seen by the rows are then sums of y of one
sign, ``q_i = q0 + i dt dq0 + dt sum_{k<i} (v_k + v_{k+1}) / 2``, not growing weights: on the
7-joint Panda at N = 20 the Hessian's condition number is 1e11 and ProxSuite's iterations per
QP fall from a median of 189 to 32 (docs/performance.md, "QP variables").
:class:`~vampc.controllers.mpc.qp.SoftQP` solves in y when given one
(``SQPSettings.qp_variables``: ``velocity``, or ``auto`` from N_c = 10 control steps on);
everything outside it stays in U.

(The positions ``q_1..q_{N_c}`` as variables, the other natural choice, make T dense, with
alternating signs: on the same QPs ProxSuite ran into 2000 iterations on all of them.)
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["VelocityVariables"]

FloatArray = NDArray[np.float64]


class VelocityVariables:
    """``U = T y``: the accelerations U from the velocity changes y (module docstring).

    Args:
        n: Joints (block size).
        control_horizon_steps: N_c, the number of blocks.
        dt_s: The prediction step dt, s.

    Attributes:
        n_u: Number of variables, ``N_c n`` (the same in U and in y).
        matrix: T, shape (n_u, n_u) (constant; the acceleration box's rows in y).
    """

    def __init__(self, n: int, control_horizon_steps: int, dt_s: float) -> None:
        self.n = int(n)
        self.n_c = int(control_horizon_steps)
        self.dt_s = float(dt_s)
        self.n_u = self.n * self.n_c
        self._inv_dt = 1.0 / self.dt_s
        self.matrix = self.right_multiply(np.eye(self.n_u))

    def velocities(self, u: FloatArray, out: FloatArray | None = None) -> FloatArray:
        """``y = T^-1 U``: ``v_k = dt sum_{j<k} u_j``, rad/s, shape (n_u,)."""
        blocks = np.cumsum(np.asarray(u).reshape(self.n_c, self.n), axis=0)
        blocks *= self.dt_s
        if out is None:
            return blocks.reshape(self.n_u)
        out[:] = blocks.reshape(self.n_u)
        return out

    def accelerations(self, y: FloatArray, out: FloatArray | None = None) -> FloatArray:
        """``U = T y``: ``u_j = (v_{j+1} - v_j) / dt``, rad/s^2, shape (n_u,)."""
        v = np.asarray(y).reshape(self.n_c, self.n)
        if out is None:
            out = np.empty(self.n_u)
        u = out.reshape(self.n_c, self.n)
        u[0] = v[0]
        np.subtract(v[1:], v[:-1], out=u[1:])
        u *= self._inv_dt
        return out

    def right_multiply(self, a: FloatArray, out: FloatArray | None = None) -> FloatArray:
        """``a T`` for ``a`` of shape (..., n_u): the rows of a written in y.

        Column block j of ``a T`` is ``(a_j - a_{j+1}) / dt`` (``a_j`` the column block of
        ``u_j``), the last one ``a_{N_c-1} / dt``. ``out`` must not share memory with ``a``.
        """
        a = np.asarray(a)
        shape = a.shape
        blocks = a.reshape(*shape[:-1], self.n_c, self.n)
        if out is None:
            out = np.empty(shape)
        o = out.reshape(blocks.shape)
        np.subtract(blocks[..., :-1, :], blocks[..., 1:, :], out=o[..., :-1, :])
        o[..., -1, :] = blocks[..., -1, :]
        out *= self._inv_dt
        return out

    def hessian(self, h: FloatArray, out: FloatArray, work: FloatArray) -> FloatArray:
        """``T^T H T`` into ``out`` (symmetric for a symmetric H), with ``work`` of H's shape."""
        self.right_multiply(h, out=work)  # H T
        self.right_multiply(work.T, out=out)  # (H T)^T T = T^T H T (H symmetric)
        # Symmetric to the last bit (the two differences round differently).
        np.add(out, out.T, out=work)
        np.multiply(work, 0.5, out=out)
        return out
