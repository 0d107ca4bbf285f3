"""Constraint families of the MPC programme (docs/mpc.md, "Constraints"), as linearised QP rows.

Each family turns the current :class:`~vampc.controllers.mpc.prediction.Linearisation` (a guess
``U_g`` and the predicted trajectory there) into two-sided rows::

    lower <= g(U) ~ value + jacobian (U - U_g) <= upper

where ``value = g(U_g)`` is the exact nonlinear value at the guess. The QP layer turns them into
``lower - value + jacobian U_g <= jacobian U <= upper - value + jacobian U_g`` and adds one slack
per soft row (``docs/mpc.md``: ``g - sigma <= h``, ``sigma >= 0``, cost ``rho sigma``; a two-sided
row shares one slack between its sides, since at most one side can be violated). The exact
violation of a row at the guess is ``max(0, value - upper, lower - value)``.

Families (units of the rows): acceleration box (rad/s^2, as box bounds on U), torque (N m,
Eq. 24-25), image bounds (px, Eq. 27), force limit (N, Eq. 28; at the grid points and the
force sub-steps inside the intervals), terminal feature error (px,
Eq. 26), joint positions (rad) and velocities (rad/s) (Eq. 22c), depth (m, not in the paper:
predicted depths >= Z_min, docs/mpc.md "Depth rows"). The ``classical`` controller
stacks the same families without torque and force (:func:`build_constraints`).

Every family preallocates its row buffers once and overwrites them on each :meth:`linearise`;
the constant parts (bounds, constant Jacobians) are written once, at construction.
:meth:`MPCConstraint.bind` moves them into views of a solver's stacked rows (the SQP's QP rows),
so that a linearisation writes each row once, where the QP reads it.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import numpy as np
from numpy.typing import NDArray

from vampc.controllers.mpc.substeps import force_substep_schedule, force_substep_upper
from vampc.errors import ConfigError, ControllerError

if TYPE_CHECKING:
    from vampc.controllers.base import ControllerContext
    from vampc.controllers.mpc.prediction import Linearisation, PredictionMatrices
    from vampc.controllers.mpc.problem import MPCProgramme, MPCStage
    from vampc.controllers.mpc.substeps import ForceSubsteps
    from vampc.model.features import PointFeatures

__all__ = [
    "AccelerationBox",
    "ConstraintRows",
    "DepthLimits",
    "ForceLimit",
    "ImageBounds",
    "JointLimits",
    "MPCConstraint",
    "TerminalFeature",
    "TorqueLimits",
    "build_constraints",
    "depths_vary",
    "families",
    "row_violation",
    "torque_bounds_Nm",
    "torque_row_bounds_Nm",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# The terminal half-space is skipped below this feature error norm (docs/mpc.md), px.
_TERMINAL_MIN_NORM_PX = 1e-9


@dataclass(eq=False, slots=True)
class ConstraintRows:
    """Linearised two-sided rows of one family at one guess (buffers owned by the family).

    Attributes:
        family: Family name (``vampc.controllers.mpc.sqp.CONSTRAINT_FAMILIES``).
        jacobian: dg/dU, shape (r, N_c n).
        value: g(U_g), shape (r,).
        lower: Lower bounds (``-inf`` for none), shape (r,).
        upper: Upper bounds (``+inf`` for none), shape (r,).
        soft: Which rows are soft (have a slack), shape (r,), constant.
    """

    family: str
    jacobian: FloatArray
    value: FloatArray
    lower: FloatArray
    upper: FloatArray
    soft: BoolArray

    @property
    def n_rows(self) -> int:
        """Number of rows r."""
        return int(self.value.shape[0])

    def violation(self) -> FloatArray:
        """Exact violation of each row at the guess, ``max(0, value - upper, lower - value)``."""
        return row_violation(self.value, self.lower, self.upper)


def row_violation(value: FloatArray, lower: FloatArray, upper: FloatArray) -> FloatArray:
    """``max(0, value - upper, lower - value)`` elementwise (infinite bounds never violated)."""
    return np.maximum(np.maximum(value - upper, lower - value), 0.0)


class MPCConstraint(ABC):
    """One constraint family of docs/mpc.md.

    Subclasses set ``family`` and fill their :class:`ConstraintRows` in :meth:`linearise`. The
    number of rows is fixed at construction (the QP keeps a constant row count); rows that do not
    apply at a call are written as ``-inf <= 0 <= +inf``.

    Args:
        n_rows: Number of rows.
        n_u: Number of decision variables N_c n.
        soft: Soft mask, shape (n_rows,) (or a bool for all rows).
    """

    family: ClassVar[str]

    def __init__(self, n_rows: int, n_u: int, soft: bool | BoolArray) -> None:
        soft_mask = np.empty(n_rows, dtype=bool)
        soft_mask[:] = soft
        soft_mask.setflags(write=False)
        self.rows = ConstraintRows(
            family=self.family,
            jacobian=np.zeros((n_rows, n_u)),
            value=np.zeros(n_rows),
            lower=np.full(n_rows, -np.inf),
            upper=np.full(n_rows, np.inf),
            soft=soft_mask,
        )

    @property
    def n_rows(self) -> int:
        """Number of QP rows of this family."""
        return self.rows.n_rows

    def box(self) -> tuple[FloatArray, FloatArray] | None:
        """Bounds on U itself, ``(lower, upper)`` (N_c n,), or None if the family has none."""
        return None

    def bind(
        self, jacobian: FloatArray, value: FloatArray, lower: FloatArray, upper: FloatArray
    ) -> None:
        """Move the rows into the given buffers (views of a solver's stacked rows).

        The current content (the constant parts: bounds, a constant Jacobian) is copied once;
        :meth:`linearise` then writes straight into the stacked rows, with no copy per call. A
        read-only Jacobian (constant) stays read-only.

        Args:
            jacobian: Buffer of shape (r, N_c n).
            value: Buffer of shape (r,).
            lower: Buffer of shape (r,).
            upper: Buffer of shape (r,).

        Raises:
            ControllerError: If a buffer does not have the family's shape.
        """
        rows = self.rows
        pairs = ((jacobian, rows.jacobian), (value, rows.value), (lower, rows.lower))
        for new, old in (*pairs, (upper, rows.upper)):
            if new.shape != old.shape:
                raise ControllerError(
                    f"{self.family} rows: buffer of shape {new.shape}, expected {old.shape}"
                )
            new[...] = old
        if not rows.jacobian.flags.writeable:
            jacobian.setflags(write=False)
        self.rows = ConstraintRows(self.family, jacobian, value, lower, upper, rows.soft)

    @abstractmethod
    def linearise(self, lin: Linearisation, stage: MPCStage) -> ConstraintRows:
        """Fill and return the family's rows at the guess of ``lin``.

        Args:
            lin: The prediction and its derivatives at the guess.
            stage: The data of this MPC call.

        Returns:
            The family's :class:`ConstraintRows` (its own buffers, overwritten next call).
        """


def _per_joint(values: FloatArray, n: int, name: str) -> FloatArray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.shape != (n,):
        raise ControllerError(f"{name} must have shape ({n},), got {arr.shape}")
    return arr


def torque_bounds_Nm(torque_limit_Nm: FloatArray, margin_Nm: float) -> FloatArray:
    """The torque rows' bound ``T_max - m_T`` per joint, N m (Eq. 24-25 with the margin).

    Args:
        torque_limit_Nm: Symmetric limits T_max = -T_min per joint, N m, shape (n,).
        margin_Nm: m_T, N m (>= 0, checked by :class:`~vampc.controllers.mpc.problem.MPCProgramme`).

    Raises:
        ConfigError: Key ``torque_margin_Nm``, if the margin leaves no room within a limit.
    """
    limit = np.asarray(torque_limit_Nm, dtype=np.float64)
    bound = limit - margin_Nm
    if np.any(bound <= 0.0):
        raise ConfigError(
            f"{margin_Nm} N m leaves no room within the torque limits {limit.tolist()} N m",
            key="torque_margin_Nm",
            value=margin_Nm,
        )
    return bound


def torque_row_bounds_Nm(
    torque_limit_Nm: FloatArray,
    margin_Nm: float,
    margin_beyond_first_Nm: float,
    horizon_steps: int,
) -> FloatArray:
    """The upper bounds of the torque rows of every step, N m (lower bounds: their negatives).

    Step 0: ``T_max - m_T``; steps i >= 1: ``T_max - m_T - m_T'`` (Eq. 24-25 with the margins;
    docs/mpc.md, "Braking under saturation").

    Args:
        torque_limit_Nm: Symmetric limits T_max = -T_min per joint, N m, shape (n,).
        margin_Nm: m_T, N m (>= 0).
        margin_beyond_first_Nm: m_T', N m (>= 0), the extra margin of steps i >= 1.
        horizon_steps: N_p.

    Returns:
        The bounds, shape (N_p, n).

    Raises:
        ConfigError: Key ``torque_margin_Nm`` if m_T leaves no room within a limit, key
            ``torque_margin_beyond_first_Nm`` if m_T + m_T' does.
    """
    first = torque_bounds_Nm(torque_limit_Nm, margin_Nm)
    later = first - margin_beyond_first_Nm
    if horizon_steps > 1 and np.any(later <= 0.0):
        raise ConfigError(
            f"{margin_beyond_first_Nm} N m on top of torque_margin_Nm = {margin_Nm} N m leaves "
            f"no room within the torque limits {np.asarray(torque_limit_Nm).tolist()} N m",
            key="torque_margin_beyond_first_Nm",
            value=margin_beyond_first_Nm,
        )
    bounds = np.empty((horizon_steps, first.shape[0]))
    bounds[0] = first
    bounds[1:] = later
    return bounds


class AccelerationBox(MPCConstraint):
    """A: ``-a_max <= u_i <= a_max`` (Eq. 22b, Eq. 30), hard, as ProxSuite box bounds on U.

    Args:
        acceleration_limit_rad_s2: a_max per joint, rad/s^2, shape (n,).
        control_horizon_steps: N_c.
    """

    family = "acceleration"

    def __init__(self, acceleration_limit_rad_s2: FloatArray, control_horizon_steps: int) -> None:
        limit = np.asarray(acceleration_limit_rad_s2, dtype=np.float64)
        if limit.ndim != 1 or not np.all(limit > 0.0):
            raise ControllerError(
                f"acceleration_limit_rad_s2 must be a positive 1-D array, got {limit}"
            )
        n_u = limit.shape[0] * control_horizon_steps
        super().__init__(0, n_u, False)
        self._upper = np.tile(limit, control_horizon_steps)
        self._lower = -self._upper
        for a in (self._upper, self._lower):
            a.setflags(write=False)

    def box(self) -> tuple[FloatArray, FloatArray]:
        """``(-a_max, a_max)`` tiled over the control horizon, rad/s^2, shape (N_c n,)."""
        return self._lower, self._upper

    def linearise(self, lin: Linearisation, stage: MPCStage) -> ConstraintRows:
        """No rows: the box is passed to the QP as variable bounds."""
        return self.rows


class TorqueLimits(MPCConstraint):
    """T: ``T_min + m_i <= M u_i + C dq_i + G + J^T f_i + o <= T_max - m_i``, i = 0 .. N_p - 1.

    Eq. 24-25 in exact linear form for a non-diagonal M (docs/paper_notes.md), with the margin
    ``m_0 = m_T`` at step 0 and ``m_i = m_T + m_T'`` at the later steps
    (:func:`torque_row_bounds_Nm`). Step 0 is hard; steps >= 1 are soft if
    ``soft_beyond_first``. ``o`` is the stage's ``torque_offset_Nm`` (the disturbance
    observer's ``-r``; zero when None).

    Args:
        torque_limit_Nm: Symmetric limits T_max = -T_min per joint, N m, shape (n,).
        margin_Nm: m_T, N m (>= 0).
        horizon_steps: N_p.
        n_u: N_c n.
        soft_beyond_first: Give steps >= 1 slacks.
        margin_beyond_first_Nm: m_T', the extra margin of steps >= 1, N m (>= 0).

    Raises:
        ConfigError: If the margins leave no room within the limits
            (:func:`torque_row_bounds_Nm`).
    """

    family = "torque"

    def __init__(
        self,
        torque_limit_Nm: FloatArray,
        margin_Nm: float,
        horizon_steps: int,
        n_u: int,
        soft_beyond_first: bool = True,
        margin_beyond_first_Nm: float = 0.0,
    ) -> None:
        bounds = torque_row_bounds_Nm(
            torque_limit_Nm, margin_Nm, margin_beyond_first_Nm, horizon_steps
        )
        n = bounds.shape[1]
        soft = np.zeros(horizon_steps * n, dtype=bool)
        soft[n:] = soft_beyond_first
        super().__init__(horizon_steps * n, n_u, soft)
        self.rows.upper[:] = bounds.reshape(-1)
        self.rows.lower[:] = -self.rows.upper

    def linearise(self, lin: Linearisation, stage: MPCStage) -> ConstraintRows:
        """Rows from the predicted torques and their exact derivative (Eq. 24)."""
        rows = self.rows
        offset = stage.torque_offset_Nm
        if offset is None:
            rows.value[:] = lin.tau.reshape(-1)
        else:  # the applied torque is T + offset (held over the horizon: one row per step)
            np.add(lin.tau, offset, out=rows.value.reshape(lin.tau.shape))
        rows.jacobian[:] = lin.dtau_du.reshape(rows.n_rows, -1)
        return rows


class ImageBounds(MPCConstraint):
    """I: ``s_min <= s_i <= s_max``, i = 1 .. N_p (Eq. 27), soft.

    Args:
        image_lower_px: s_min per feature coordinate, px, shape (2k,).
        image_upper_px: s_max per feature coordinate, px, shape (2k,).
        horizon_steps: N_p.
        n_u: N_c n.
    """

    family = "image"

    def __init__(
        self, image_lower_px: FloatArray, image_upper_px: FloatArray, horizon_steps: int, n_u: int
    ) -> None:
        lower = np.asarray(image_lower_px, dtype=np.float64)
        upper = np.asarray(image_upper_px, dtype=np.float64)
        if lower.shape != upper.shape or lower.ndim != 1 or np.any(lower > upper):
            raise ControllerError(
                f"image bounds must be 1-D arrays of one shape with lower <= upper, got "
                f"{lower} and {upper}"
            )
        super().__init__(horizon_steps * lower.shape[0], n_u, True)
        self.rows.lower[:] = np.tile(lower, horizon_steps)
        self.rows.upper[:] = np.tile(upper, horizon_steps)

    def linearise(self, lin: Linearisation, stage: MPCStage) -> ConstraintRows:
        """Rows from the predicted features s_1 .. s_N_p and ds/dU."""
        rows = self.rows
        rows.value[:] = lin.s[1:].reshape(-1)
        rows.jacobian[:] = lin.ds_du[1:].reshape(rows.n_rows, -1)
        return rows


class ForceLimit(MPCConstraint):
    """F: ``K phi <= F* + delta_f`` at the grid points and the sub-steps (Eq. 28), soft.

    The smooth form of ``F <= F* + delta_f`` (docs/mpc.md). Rows ``0 .. N_p - 1`` are the grid
    points ``i = 1 .. N_p`` (bounds ``stage.force_upper_N``), rows ``N_p ..`` the force sub-steps
    of :func:`~vampc.controllers.mpc.substeps.force_substep_schedule` inside the intervals
    (bounds :func:`~vampc.controllers.mpc.substeps.force_substep_upper`). Rows are inactive
    when no environment plane lies along the force direction. ``K`` is the stiffness of the
    linearisation's force model (``Linearisation.contact_stiffness_N_per_m``: the stage's
    ``contact_stiffness_N_per_m``, else the programme's ``k_fm_N_per_m``).

    Args:
        horizon_steps: N_p.
        n_u: N_c n.
        substeps: The force sub-steps, or None for the grid points only.
    """

    family = "force"

    def __init__(
        self,
        horizon_steps: int,
        n_u: int,
        substeps: ForceSubsteps | None = None,
    ) -> None:
        self.substeps = substeps
        self.n_substeps = 0 if substeps is None else substeps.count
        super().__init__(horizon_steps + self.n_substeps, n_u, True)
        self._n_p = int(horizon_steps)

    def linearise(self, lin: Linearisation, stage: MPCStage) -> ConstraintRows:
        """Rows from the predicted penetration; upper bounds from the stage's force bounds."""
        rows = self.rows
        if not lin.has_force_model:
            rows.value[:] = 0.0
            rows.jacobian[:] = 0.0
            rows.upper[:] = np.inf
            return rows
        n_p, k = self._n_p, lin.contact_stiffness_N_per_m
        np.multiply(lin.phi[1:], k, out=rows.value[:n_p])
        np.multiply(lin.dphi_du[1:], k, out=rows.jacobian[:n_p])
        rows.upper[:n_p] = stage.force_upper_N
        if self.n_substeps:
            substeps = self.substeps
            if substeps is None:
                # n_substeps > 0 only when substeps were given (see __init__).
                raise RuntimeError("ForceLimit: substeps missing (internal error)")
            np.multiply(lin.substep_phi, k, out=rows.value[n_p:])
            np.multiply(lin.substep_dphi_du, k, out=rows.jacobian[n_p:])
            rows.upper[n_p:] = force_substep_upper(stage, substeps)
        return rows


class TerminalFeature(MPCConstraint):
    """E: ``||s_N_p - s_r,N_p|| <= delta_tc`` (Eq. 26), soft, linearised at the guess.

    The row is the supporting half-space ``e_g^T e / ||e_g|| <= delta_tc`` of the norm at the
    guess error ``e_g`` (value ``||e_g||``, gradient ``e_g^T ds_N/dU / ||e_g||``); it is skipped
    (value 0) when ``||e_g|| < 1e-9`` px.

    Args:
        terminal_tolerance_px: delta_tc, px (> 0, checked by
            :class:`~vampc.controllers.mpc.problem.MPCProgramme`).
        n_u: N_c n.
    """

    family = "terminal"

    def __init__(self, terminal_tolerance_px: float, n_u: int) -> None:
        super().__init__(1, n_u, True)
        self.rows.upper[:] = terminal_tolerance_px

    def linearise(self, lin: Linearisation, stage: MPCStage) -> ConstraintRows:
        """The half-space row at the guess."""
        rows = self.rows
        error = lin.s[-1] - stage.reference_features_px[-1]
        norm = math.sqrt(float(error @ error))  # correctly rounded, as np.sqrt
        if norm < _TERMINAL_MIN_NORM_PX:
            rows.value[0] = 0.0
            rows.jacobian[:] = 0.0
            return rows
        rows.value[0] = norm
        np.matmul(error / norm, lin.ds_du[-1], out=rows.jacobian[0])
        return rows


class JointLimits(MPCConstraint):
    """Q: joint position or velocity limits at the predicted steps i = 1 .. N_p (Eq. 22c), soft.

    Positions: ``q_min <= q_i <= q_max`` (family ``joint_position``, rad); velocities:
    ``-dq_max <= dq_i <= dq_max`` (family ``joint_velocity``, rad/s). The rows are exactly linear
    in U (constant Jacobian S_q or S_dq).

    Args:
        quantity: ``"position"`` or ``"velocity"``.
        lower: Lower limits per joint, shape (n,) (``-inf`` for none).
        upper: Upper limits per joint, shape (n,) (``+inf`` for none).
        matrices: The predictor's constant condensing matrices.
    """

    family = "joint_position"

    def __init__(
        self, quantity: str, lower: FloatArray, upper: FloatArray, matrices: PredictionMatrices
    ) -> None:
        if quantity not in ("position", "velocity"):
            raise ControllerError(
                f"JointLimits quantity must be 'position' or 'velocity', got {quantity!r}"
            )
        self.family = f"joint_{quantity}"  # type: ignore[misc]
        self.quantity = quantity
        n_p1, n, n_u = matrices.q_from_u.shape
        horizon = n_p1 - 1
        lower = _per_joint(lower, n, f"joint {quantity} lower limits")
        upper = _per_joint(upper, n, f"joint {quantity} upper limits")
        if np.any(lower > upper):
            raise ControllerError(f"joint {quantity} limits: lower {lower} exceed upper {upper}")
        super().__init__(horizon * n, n_u, True)
        self.rows.lower[:] = np.tile(lower, horizon)
        self.rows.upper[:] = np.tile(upper, horizon)
        source = matrices.q_from_u if quantity == "position" else matrices.dq_from_u
        self.rows.jacobian[:] = source[1:].reshape(horizon * n, n_u)
        self.rows.jacobian.setflags(write=False)

    def linearise(self, lin: Linearisation, stage: MPCStage) -> ConstraintRows:
        """Rows from q_1 .. q_N_p or dq_1 .. dq_N_p (Jacobian constant)."""
        rows = self.rows
        rows.value[:] = (lin.q if self.quantity == "position" else lin.dq)[1:].reshape(-1)
        return rows


class DepthLimits(MPCConstraint):
    """Z: ``Z_i,j >= Z_min`` for every point j at the predicted steps i = 1 .. N_p, soft.

    Not in the paper (docs/mpc.md, "Depth rows"): it keeps the plan's predicted states in front
    of the camera, where the features of Eq. 2 are defined. Row ``(i - 1) k + j`` is point j at
    step i, value ``Z_i,j`` (the true depth, also where the linearisation clamped it) and
    Jacobian ``dZ_i,j/dU = dZ_j/dq(q_i) S_q,i``. A row is active only where the predicted depth
    at the guess is below ``activation_m``; elsewhere it is the empty row
    ``-inf <= 0 <= inf`` (zero Jacobian), so that it changes no plan whose depths all exceed
    ``activation_m``.

    Args:
        min_depth_m: Z_min, m (> 0, checked by
            :class:`~vampc.controllers.mpc.problem.MPCProgramme`).
        activation_m: The depth below which a row is active, m (> ``min_depth_m``).
        n_points: k.
        horizon_steps: N_p.
        n_u: N_c n.
    """

    family = "depth"

    def __init__(
        self, min_depth_m: float, activation_m: float, n_points: int, horizon_steps: int, n_u: int
    ) -> None:
        super().__init__(horizon_steps * n_points, n_u, True)
        self.min_depth_m = float(min_depth_m)
        self.activation_m = float(activation_m)
        self._empty = True  # every row is -inf <= 0 <= inf (as written by __init__)

    def linearise(self, lin: Linearisation, stage: MPCStage) -> ConstraintRows:
        """Rows from the predicted depths Z_1 .. Z_N_p and dZ/dU, where active."""
        rows = self.rows
        depth = lin.depth_m[1:].reshape(-1)
        active = depth < self.activation_m  # False for NaN: the feature model refused it
        if not active.any():
            if not self._empty:
                rows.value[:] = 0.0
                rows.jacobian[:] = 0.0
                rows.lower[:] = -np.inf
                self._empty = True
            return rows
        self._empty = False
        rows.value[:] = np.where(active, depth, 0.0)
        rows.jacobian[:] = lin.ddepth_du[1:].reshape(rows.n_rows, -1)
        rows.jacobian[~active] = 0.0
        rows.lower[:] = np.where(active, self.min_depth_m, -np.inf)
        return rows


def build_constraints(
    context: ControllerContext, programme: MPCProgramme, matrices: PredictionMatrices
) -> list[MPCConstraint]:
    """The constraint stack of docs/mpc.md for one controller.

    Order: acceleration box, torque (if ``programme.torque_limits``), image, force (if
    ``programme.force_limit``; grid points, then the sub-steps of
    :func:`~vampc.controllers.mpc.prediction.force_substep_schedule`), terminal, joint
    positions, joint velocities, depth (if the depths vary with q, :func:`depths_vary`).

    Args:
        context: The controller's limits.
        programme: The programme (which families, tolerances, margins).
        matrices: The predictor's condensing matrices.

    Returns:
        The constraint families.

    Raises:
        ControllerError: If a limit of the context has the wrong shape or is inconsistent.
        ConfigError: If ``programme.torque_margin_Nm`` (or with
            ``programme.torque_margin_beyond_first_Nm``) leaves no room within the torque limits.
    """
    n_p1, n, n_u = matrices.q_from_u.shape
    n_p = n_p1 - 1
    n_c = n_u // n
    stack: list[MPCConstraint] = [AccelerationBox(context.acceleration_limit_rad_s2, n_c)]
    if programme.torque_limits:
        stack.append(
            TorqueLimits(
                _per_joint(context.torque_limit_Nm, n, "torque_limit_Nm"),
                programme.torque_margin_Nm,
                n_p,
                n_u,
                programme.soft_torque_beyond_first,
                programme.torque_margin_beyond_first_Nm,
            )
        )
    stack.append(ImageBounds(context.image_lower_px, context.image_upper_px, n_p, n_u))
    if programme.force_limit:
        substeps = force_substep_schedule(programme)
        stack.append(ForceLimit(n_p, n_u, substeps))
    stack.append(TerminalFeature(programme.terminal_tolerance_px, n_u))
    velocity = _per_joint(context.velocity_limit_rad_s, n, "velocity_limit_rad_s")
    stack.append(
        JointLimits("position", context.position_lower_rad, context.position_upper_rad, matrices)
    )
    stack.append(JointLimits("velocity", -velocity, velocity, matrices))
    if depths_vary(context.features):
        stack.append(
            DepthLimits(
                programme.min_depth_m,
                programme.depth_activation_m,
                context.features.n_points,
                n_p,
                n_u,
            )
        )
    return stack


#: Fractions of the way from the lower to the upper joint limits at which
#: :func:`depths_vary` compares the depths (unlimited joints: from -1 to 1 rad).
_DEPTH_PROBE_FRACTIONS = (0.23, 0.37, 0.61, 0.79)


def depths_vary(features: PointFeatures) -> bool:
    """Whether the depths of the feature points change with the joint configuration.

    False when the depths are the same, bit for bit, at four configurations spread over the
    joint ranges: the points move in a plane parallel to the image plane of a fixed camera (the
    paper's planar arm seen along its normal) or are fixed in the world and seen by a fixed
    camera. The depth rows (:class:`DepthLimits`) of such a programme would be constant, and
    :func:`build_constraints` omits them.

    Args:
        features: The controller's feature model.
    """
    limits = features.robot.limits
    lower = np.where(np.isfinite(limits.position_lower_rad), limits.position_lower_rad, -1.0)
    upper = np.where(np.isfinite(limits.position_upper_rad), limits.position_upper_rad, 1.0)
    first = None
    for fraction in _DEPTH_PROBE_FRACTIONS:
        depths = features.depths(lower + fraction * (upper - lower))
        if first is None:
            first = depths
        elif not np.array_equal(depths, first):
            return True
    return False


def families(stack: Sequence[MPCConstraint]) -> list[str]:
    """Family names of a constraint stack, in order."""
    return [c.family for c in stack]
