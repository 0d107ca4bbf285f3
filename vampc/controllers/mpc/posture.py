"""The posture term of the MPC cost: the joint motion the features do not see (docs/mpc.md).

Not in the paper. Where the image features do not pin every joint (a 7-joint arm whose camera
pose fixes 6 of them, four points seen by a wrist camera), the programme of Eq. 21 leaves the
self-motion free: its only cost is ``q_u |u|^2``, so the plan drifts along it (1.6 rad/s in the
first 0.5 s on the 7-joint Panda) until the predicted features leave the image. The posture
term

    J_q = q_posture sum_{i=1}^{N_p} (q_i - q_p)^T W (q_i - q_p),    W = R^T R,

pulls the predicted joints q_i toward a posture q_p in the directions the features do not see:
``W = V diag(lambda^2 / (sigma_j^2 + lambda^2)) V^T`` from the singular values sigma_j and right
singular vectors V of the feature Jacobian ``J_s(q0)`` (Eq. 5-6) at the measured joints,
``lambda = NULL_SPACE_DAMPING sigma_max`` (a damped null-space projector: 1 along the null
space, about ``(lambda / sigma)^2`` along what the features see, no rank decision). The q_i are
affine in U (Eq. 23), so the term is an exact quadratic in U: its Gauss-Newton model is the
term itself.

:func:`posture_weight_sqrt` computes R, :func:`stage_posture` R and q_p of a stage (the SQP,
:mod:`~vampc.controllers.mpc.sqp`, and the IPOPT reference, :mod:`~vampc.controllers.mpc.ipopt`,
both take them from it), :func:`posture_cost` evaluates J_q, and :func:`add_posture_to_qp` adds
its Hessian and gradient to a QP in U.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from vampc.controllers.mpc.problem import MPCStage
    from vampc.model.features import PointFeatures

__all__ = [
    "NULL_SPACE_DAMPING",
    "add_posture_to_qp",
    "posture_cost",
    "posture_weight_sqrt",
    "stage_posture",
]

FloatArray = NDArray[np.float64]

#: lambda / sigma_max of the damped null-space projector W: a direction whose singular value is
#: 1e-3 of the largest gets half the weight, one at 1e-2 about 1e-2 of it, one the features see
#: well (sigma near sigma_max) about 1e-6.
NULL_SPACE_DAMPING = 1e-3


def posture_weight_sqrt(
    features_jacobian_px_per_rad: FloatArray, damping: float = NULL_SPACE_DAMPING
) -> FloatArray:
    """R with ``R^T R = W``, the damped projector onto the null space of ``J_s`` (module doc).

    Args:
        features_jacobian_px_per_rad: ``J_s(q0)``, px/rad, shape (m, n).
        damping: lambda / sigma_max (> 0).

    Returns:
        R, shape (n, n): row j is ``sqrt(w_j) v_j^T`` (W = I where ``J_s`` is zero).
    """
    jac = np.asarray(features_jacobian_px_per_rad, dtype=np.float64)
    n = jac.shape[1]
    _, singular, vt = np.linalg.svd(jac, full_matrices=True)
    sigma = np.zeros(n)
    sigma[: singular.shape[0]] = singular[:n]
    lam = damping * float(sigma.max(initial=0.0))
    if lam == 0.0:
        return np.eye(n)
    weights = lam * lam / (sigma * sigma + lam * lam)
    return np.sqrt(weights)[:, None] * vt


def stage_posture(features: PointFeatures, stage: MPCStage) -> tuple[FloatArray, FloatArray]:
    """R and q_p of the posture term for ``stage``.

    Args:
        features: The controller's feature model (its Jacobian at the stage's ``q0``).
        stage: The stage: ``q0`` and ``posture_q_rad`` (None: ``q0``).

    Returns:
        R (:func:`posture_weight_sqrt` of ``J_s(q0)``), shape (n, n), and q_p, rad, shape (n,).
    """
    q0 = stage.q0
    q_p = q0 if stage.posture_q_rad is None else stage.posture_q_rad
    return posture_weight_sqrt(features.jacobian(q0)), np.asarray(q_p, dtype=np.float64)


def posture_cost(
    q_pred_rad: FloatArray, posture_q_rad: FloatArray, weight_sqrt: FloatArray, q_posture: float
) -> float:
    """``J_q = q_posture sum_i |R (q_i - q_p)|^2`` over the predicted states q_1 .. q_N_p.

    Args:
        q_pred_rad: Predicted joints q_1 .. q_N_p, rad, shape (N_p, n).
        posture_q_rad: The posture q_p, rad, shape (n,).
        weight_sqrt: R (:func:`posture_weight_sqrt`), shape (n, n).
        q_posture: The weight, 1/rad^2.
    """
    r = (q_pred_rad - posture_q_rad) @ weight_sqrt.T
    return float(q_posture * np.vdot(r, r))


def add_posture_to_qp(
    hessian: FloatArray,
    gradient: FloatArray,
    q_lin_rad: FloatArray,
    q_from_u: FloatArray,
    u_lin: FloatArray,
    posture_q_rad: FloatArray,
    weight_sqrt: FloatArray,
    weight: float,
) -> None:
    """Add ``weight * sum_i |R (q_i(U) - q_p)|^2`` to the QP ``1/2 U^T H U + g^T U`` in place.

    ``q_i(U) = q_i(U_lin) + S_q,i (U - U_lin)`` (Eq. 23, exact): ``H += 2 weight M^T M`` and
    ``g += 2 weight M^T c`` with ``M_i = R S_q,i`` and ``c_i = R (q_i(U_lin) - q_p) - M_i U_lin``.

    Args:
        hessian: H, shape (n_u, n_u), modified.
        gradient: g, shape (n_u,), modified.
        q_lin_rad: q_1 .. q_N_p at ``u_lin``, rad, shape (N_p, n).
        q_from_u: S_q,1 .. S_q,N_p, shape (N_p, n, n_u).
        u_lin: The plan the states are evaluated at, shape (n_u,).
        posture_q_rad: q_p, rad, shape (n,).
        weight_sqrt: R, shape (n, n).
        weight: The weight of the term in the QP's objective units (q_posture times the QP's
            objective scale).
    """
    m = np.matmul(weight_sqrt, q_from_u).reshape(-1, u_lin.shape[0])  # (N_p n, n_u)
    c = ((q_lin_rad - posture_q_rad) @ weight_sqrt.T).reshape(-1) - m @ u_lin
    hessian += (2.0 * weight) * (m.T @ m)
    gradient += (2.0 * weight) * (m.T @ c)
