"""Condensed prediction model of the MPC (Eq. 23 as written down in docs/mpc.md).

With piecewise-constant accelerations ``u_i`` integrated exactly over steps of ``dt``::

    q_{i+1}  = q_i + dt dq_i + dt^2/2 u_i        (Eq. 23, rows 1-2; exact, linear in U)
    dq_{i+1} = dq_i + dt u_i

so that, with ``u_i = u_{min(i, N_c - 1)}`` (Section 4.1) and ``U = (u_0, ..., u_{N_c-1})``::

    q_i  = q0 + i dt dq0 + S_q,i  U,     S_q,i  = sum_{j<i} dt^2 (i - j - 1/2) E_j
    dq_i = dq0 + S_dq,i U,               S_dq,i = sum_{j<i} dt E_j

with ``E_j`` the (n, N_c n) selection of ``u_j`` from ``U``. ``S_q``, ``S_dq`` and ``E`` are
constant: :class:`Predictor` builds them once; :func:`predict_states` evaluates the two rows.
The nonlinear terms are evaluated per SQP iteration at the predicted states by
:meth:`Predictor.linearise`, which fills a preallocated :class:`Linearisation`:

- features ``s_i = s0 + sigma(q_i) - sigma(q0)`` (docs/mpc.md) and ``ds_i/dU = J_s(q_i) S_q,i``;
- the penetration ``phi_i = phi0 + d . (p(q_i) - p(q0))`` along the force direction ``d``, the
  normal force ``F_i = K max(0, phi_i)`` (Eq. 10 with K_M = K_D = 0) and ``dphi_i/dU``, with
  ``phi0`` and ``K`` the stage's (``MPCStage.initial_penetration_m`` and
  ``contact_stiffness_N_per_m``, the controller's estimate of the contact) or, where the stage
  leaves them None, ``phi0`` from the measured force or the model plane and ``K = K_fm``;
- the same penetration at the force sub-steps ``tau_k = i dt + theta`` inside the intervals
  (:func:`force_substep_schedule`), at the exact constant-acceleration state
  ``q(tau_k) = q_i + theta dq_i + theta^2/2 u_i = q0 + tau_k dq0 + S_q(tau_k) U`` (linear in U,
  constant ``S_q(tau_k) = S_q,i + theta S_dq,i + theta^2/2 E_i``), with one forward-kinematics
  pass per sub-step for ``p(q(tau_k))`` and ``d^T J(q(tau_k))``, the rest batched;
- the torques of the T rows (Eq. 24 solved for T), ``i = 0 .. N_p - 1``::

      tau_i = M(q_i) u_i + C(q_i, dq_i) dq_i + G(q_i) + J(q_i)^T f_i,   f_i = F_i d

  and their exact derivative ``dtau_i/dU = dtau/dq S_q,i + dtau/ddq S_dq,i + M E_i``. The RNEA
  part comes from ``pinocchio.computeRNEADerivatives`` (one call per predicted state, which also
  leaves the end-effector Jacobian and placement in the workspace). The derivative of
  ``J(q)^T f`` for a world-fixed ``f`` is the Hessian of the potential ``f . p(q)``; it is
  computed exactly as the generalised-gravity derivative of an auxiliary model that carries a
  unit point mass at the tool point under the "gravity" ``-f`` (so that ``G_aux = J^T f``), plus
  ``K J^T d d^T J`` for the dependence of ``f_i`` on ``q_i`` while in contact.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from vampc.controllers.mpc.substeps import ForceSubsteps, force_substep_schedule
from vampc.errors import ControllerError
from vampc.model.camera import check_depths
from vampc.model.contact import find_contact_plane  # re-exported: its former home
from vampc.model.features import FrameStates

if TYPE_CHECKING:
    from vampc.controllers.mpc.problem import MPCProgramme, MPCStage
    from vampc.model.contact import ContactPlane, Environment
    from vampc.model.features import PointFeatures
    from vampc.model.robot import RobotModel

__all__ = [
    "Linearisation",
    "PredictionMatrices",
    "Predictor",
    "find_contact_plane",
    "predict_states",
]

FloatArray = NDArray[np.float64]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True, eq=False)
class PredictionMatrices:
    """Constant condensing matrices of Eq. 23 (read-only arrays).

    Attributes:
        q_from_u: S_q, shape (N_p + 1, n, N_c n): q_i = q0 + i dt dq0 + S_q,i U (rad per rad/s^2).
        dq_from_u: S_dq, shape (N_p + 1, n, N_c n): dq_i = dq0 + S_dq,i U (rad/s per rad/s^2).
        input_selection: E, shape (N_p, n, N_c n): u_i = E_i U.
        step_time_s: i dt, shape (N_p + 1,), s.
        substep_q_from_u: S_q(tau_k) of the force sub-steps, shape (n_sub, n, N_c n):
            q(tau_k) = q0 + tau_k dq0 + S_q(tau_k) U.
        substep_time_s: tau_k, s, shape (n_sub,).
    """

    q_from_u: FloatArray
    dq_from_u: FloatArray
    input_selection: FloatArray
    step_time_s: FloatArray
    substep_q_from_u: FloatArray
    substep_time_s: FloatArray

    @classmethod
    def build(
        cls,
        n: int,
        horizon_steps: int,
        control_horizon_steps: int,
        dt_s: float,
        substeps: ForceSubsteps | None = None,
    ):
        """Build S_q, S_dq and E for ``n`` joints (Eq. 23 condensed).

        Args:
            n: Number of joints.
            horizon_steps: N_p.
            control_horizon_steps: N_c.
            dt_s: Prediction step, s.
            substeps: Force sub-steps (:func:`force_substep_schedule`), or None for none.

        Returns:
            The matrices.
        """
        n_p, n_c = horizon_steps, control_horizon_steps
        n_u = n_c * n
        eye = np.eye(n)
        selection = np.zeros((n_p, n, n_u))
        for j in range(n_p):
            b = min(j, n_c - 1)
            selection[j, :, b * n : (b + 1) * n] = eye
        q_from_u = np.zeros((n_p + 1, n, n_u))
        dq_from_u = np.zeros((n_p + 1, n, n_u))
        for i in range(1, n_p + 1):
            for j in range(i):
                q_from_u[i] += dt_s**2 * (i - j - 0.5) * selection[j]
                dq_from_u[i] += dt_s * selection[j]
        step_time = dt_s * np.arange(n_p + 1, dtype=np.float64)
        n_sub = 0 if substeps is None else substeps.count
        sub_q = np.zeros((n_sub, n, n_u))
        sub_time = np.zeros(n_sub)
        if substeps is not None:
            for k, (i, theta) in enumerate(zip(substeps.interval, substeps.offset_s, strict=True)):
                # q(i dt + theta) = q_i + theta dq_i + theta^2 / 2 u_i (exact, Eq. 23).
                sub_q[k] = q_from_u[i] + theta * dq_from_u[i] + 0.5 * theta**2 * selection[i]
                sub_time[k] = dt_s * i + theta
        for a in (q_from_u, dq_from_u, selection, step_time, sub_q, sub_time):
            a.setflags(write=False)
        return cls(q_from_u, dq_from_u, selection, step_time, sub_q, sub_time)


def predict_states(
    q0: FloatArray,
    dq0: FloatArray,
    u_flat: FloatArray,
    matrices: PredictionMatrices,
    *,
    q_out: FloatArray | None = None,
    dq_out: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """The predicted joint states of Eq. 23, condensed: affine in the plan U (docs/mpc.md).

    With piecewise-constant accelerations ``u_i = u_{min(i, N_c - 1)}`` integrated exactly over
    steps of ``dt``::

        q_i  = q0 + i dt dq0 + S_q,i  U        (Eq. 23)
        dq_i = dq0 + S_dq,i U

    Args:
        q0: Measured joint positions, rad, shape (n,).
        dq0: Measured joint velocities, rad/s, shape (n,).
        u_flat: The plan U = (u_0, ..., u_{N_c-1}), rad/s^2, shape (N_c n,).
        matrices: The condensing matrices S_q, S_dq (:meth:`PredictionMatrices.build`).
        q_out: Buffer for q, shape (N_p + 1, n), or None for a new array.
        dq_out: Buffer for dq, shape (N_p + 1, n), or None for a new array.

    Returns:
        ``(q, dq)``: q_0 .. q_N_p, rad, and dq_0 .. dq_N_p, rad/s, shape (N_p + 1, n) each
        (row 0 is the measured state).
    """
    # Eq. 23: q_i = q0 + i dt dq0 + S_q,i U, dq_i = dq0 + S_dq,i U.
    q = np.matmul(matrices.q_from_u, u_flat, out=q_out)
    q += q0
    q += matrices.step_time_s[:, None] * dq0
    dq = np.matmul(matrices.dq_from_u, u_flat, out=dq_out)
    dq += dq0
    return q, dq


@dataclass(eq=False, slots=True)
class Linearisation:
    """Predicted trajectory and its first-order expansion in U at one guess (preallocated).

    The arrays are buffers owned by the :class:`Predictor` user and overwritten by each
    :meth:`Predictor.linearise` call into them. ``nU = N_c n``; "row i" is the predicted step i.

    Attributes:
        u_flat: The guess U, rad/s^2, shape (nU,).
        u_steps: u_0 .. u_{N_p-1} at the guess, rad/s^2, shape (N_p, n).
        q: q_0 .. q_{N_p}, rad, shape (N_p + 1, n).
        dq: dq_0 .. dq_{N_p}, rad/s, shape (N_p + 1, n).
        s: s_0 .. s_{N_p}, px, shape (N_p + 1, m) (row 0 = measured s0).
        ds_du: ds_i/dU, px per rad/s^2, shape (N_p + 1, m, nU) (row 0 = 0).
        depth_m: Predicted depths Z_i of the k points in the camera frame, m, shape
            (N_p + 1, k) (row 0: at the measured q0); the true depths, also where the features
            were evaluated with a clamped depth (docs/mpc.md, "Depth rows").
        ddepth_du: dZ_i/dU, m per rad/s^2, shape (N_p + 1, k, nU) (row 0 = 0).
        ee_position_world: p(q_i), m, shape (N_p + 1, 3).
        phi: Predicted penetration along d, m, shape (N_p + 1,) (-inf rows if no force model).
        dphi_du: dphi_i/dU, m per rad/s^2, shape (N_p + 1, nU).
        force_N: F_i = K max(0, phi_i), N, shape (N_p + 1,).
        tau: Torques of the T rows, N m, shape (N_p, n).
        dtau_du: dtau_i/dU, N m per rad/s^2, shape (N_p, n, nU).
        substep_q: q(tau_k) at the force sub-steps, rad, shape (n_sub, n).
        substep_phi: Penetration at the sub-steps, m, shape (n_sub,) (-inf if no force model).
        substep_dphi_du: dphi(tau_k)/dU, m per rad/s^2, shape (n_sub, nU).
        substep_force_N: K max(0, phi(tau_k)), N, shape (n_sub,).
        has_force_model: True if an environment plane lies along the force direction.
        depth_clamped: True if a depth was below the programme's ``min_depth_m`` and the
            features there were evaluated at ``min_depth_m``.
        contact_stiffness_N_per_m: K, the stiffness of the force model of this linearisation,
            N/m (the stage's ``contact_stiffness_N_per_m``, else the programme's K_fm); the
            force rows (Eq. 28) read it.
    """

    u_flat: FloatArray
    u_steps: FloatArray
    q: FloatArray
    dq: FloatArray
    s: FloatArray
    ds_du: FloatArray
    ee_position_world: FloatArray
    phi: FloatArray
    dphi_du: FloatArray
    force_N: FloatArray
    tau: FloatArray
    dtau_du: FloatArray
    substep_q: FloatArray
    substep_phi: FloatArray
    substep_dphi_du: FloatArray
    substep_force_N: FloatArray
    depth_m: FloatArray
    ddepth_du: FloatArray
    has_force_model: bool = False
    depth_clamped: bool = False
    contact_stiffness_N_per_m: float = 0.0

    @classmethod
    def allocate(
        cls, n: int, m: int, horizon_steps: int, control_horizon_steps: int, n_substeps: int = 0
    ):
        """Allocate zeroed buffers for ``n`` joints, ``m`` features and ``n_substeps`` sub-steps."""
        n_p, n_u = horizon_steps, control_horizon_steps * n
        k = m // 2  # points
        return cls(
            u_flat=np.zeros(n_u),
            u_steps=np.zeros((n_p, n)),
            q=np.zeros((n_p + 1, n)),
            dq=np.zeros((n_p + 1, n)),
            s=np.zeros((n_p + 1, m)),
            ds_du=np.zeros((n_p + 1, m, n_u)),
            ee_position_world=np.zeros((n_p + 1, 3)),
            phi=np.zeros(n_p + 1),
            dphi_du=np.zeros((n_p + 1, n_u)),
            force_N=np.zeros(n_p + 1),
            tau=np.zeros((n_p, n)),
            dtau_du=np.zeros((n_p, n, n_u)),
            substep_q=np.zeros((n_substeps, n)),
            substep_phi=np.zeros(n_substeps),
            substep_dphi_du=np.zeros((n_substeps, n_u)),
            substep_force_N=np.zeros(n_substeps),
            depth_m=np.zeros((n_p + 1, k)),
            ddepth_du=np.zeros((n_p + 1, k, n_u)),
        )


class Predictor:
    """Evaluates the condensed prediction (Eq. 23) and its linearisation in U.

    Built once per controller; :meth:`set_stage` stores the measured state of one MPC call,
    :meth:`linearise` then evaluates any number of guesses. It owns a private Pinocchio
    workspace (the robot's own ``data`` is never touched) and is not thread-safe.

    Args:
        robot: The controller's robot model.
        features: The controller's feature model (its points, frame and camera).
        environment: The controller's environment model (planes).
        programme: The programme (horizons, dt, the default stiffness K_fm).

    Raises:
        ControllerError: If the horizons or the step are invalid, or the feature model is not
            built on a robot with the same number of joints.
    """

    def __init__(
        self,
        robot: RobotModel,
        features: PointFeatures,
        environment: Environment,
        programme: MPCProgramme,
    ) -> None:
        n_p, n_c = programme.horizon_steps, programme.control_horizon_steps
        if int(features.robot.n) != int(robot.n):
            raise ControllerError(
                f"feature model is built on a robot with {features.robot.n} joints, the MPC "
                f"robot has {robot.n}"
            )
        self.robot = robot
        self.features = features
        self.environment = environment
        self.programme = programme
        self.n = n = int(robot.n)
        self.m = int(features.dim)
        self.horizon_steps = n_p
        self.control_horizon_steps = n_c
        self.n_u = n_c * n
        #: The programme's minimum depth, m: predicted depths below it are evaluated at it.
        self.min_depth_m = float(programme.min_depth_m)
        #: The programme's K_fm, N/m: the stiffness of a stage that does not carry its own.
        self.k_fm_N_per_m = float(programme.k_fm_N_per_m)
        #: The force sub-steps (empty without family F: nobody needs their kinematics).
        self.substeps = force_substep_schedule(programme)
        self.n_substeps = self.substeps.count
        self.matrices = PredictionMatrices.build(
            n, n_p, n_c, programme.prediction_dt_s, self.substeps
        )

        self._model = robot.model
        self._data = robot.model.createData()
        self._ee_fid = int(robot.ee_frame_id)
        self._aux_model, self._aux_data = self._contact_model(robot)
        self._aux_gravity = pin.Motion.Zero()  # -f_i d, set per state in contact
        self._lower_i, self._lower_j = np.tril_indices(n, -1)

        # Stage data (set by set_stage).
        self._q0 = np.zeros(n)
        self._dq0 = np.zeros(n)
        self._q0_view = self._q0.view()
        self._dq0_view = self._dq0.view()
        self._q0_view.setflags(write=False)
        self._dq0_view.setflags(write=False)
        self._s0 = np.zeros(self.m)
        self._direction = np.zeros(3)
        self._plane: ContactPlane | None = None
        # The last direction's (environment, d) and unit d: the plane search runs once per d.
        self._direction_key: tuple[Environment, bytes] | None = None
        self._unit_direction = np.zeros(3)
        self._measured_normal_force_N = 0.0
        self._phi0 = -np.inf
        self._given_phi0: float | None = None  # the stage's initial_penetration_m
        self._stiffness = self.k_fm_N_per_m  # K of the current stage, N/m
        self._stage_set = False

        # Scratch for one linearise call, per predicted state 0 .. N_p.
        s = n_p + 1
        self._dtau_dq = np.zeros((n_p, n, n))
        self._dtau_dv = np.zeros((n_p, n, n))
        self._mass = np.zeros((n_p, n, n))
        self._ee_jac = np.zeros((s, 6, n))
        self._ee_rot = np.zeros((s, 3, 3))
        self._jp_d = np.zeros((s, n))  # d^T J(q_i)
        n_sub = self.n_substeps
        self._sub_jac = np.zeros((n_sub, 6, n))
        self._sub_pos = np.zeros((n_sub, 3))
        self._sub_jp_d = np.zeros((n_sub, n))
        fid = features.points_frame_id
        mid = features.mount_frame_id
        # Extra frames (beyond the end effector) whose placement and Jacobian the features need.
        self._points_on_ee = fid == self._ee_fid
        self._f_fid = None if fid is None or self._points_on_ee else fid
        self._f_rot = np.zeros((s, 3, 3))
        self._f_pos = np.zeros((s, 3))
        self._f_jac = np.zeros((s, 6, n))
        self._m_fid = mid
        self._m_rot = np.zeros((s, 3, 3))
        self._m_pos = np.zeros((s, 3))
        self._m_jac = np.zeros((s, 6, n))
        self._world_points = fid is None
        # The end effector's rotation is stored only when the features read it.
        self._ee_rotation_needed = self._points_on_ee and features.uses_points_rotation
        # The kinematics of the points' frame (when not the end effector) and of the camera mount
        # at the predicted states, for the feature model: views of the buffers above.
        self._f_states = FrameStates(self._f_rot, self._f_pos, self._f_jac)
        self._m_states = None if mid is None else FrameStates(self._m_rot, self._m_pos, self._m_jac)

    @staticmethod
    def _contact_model(robot: RobotModel) -> tuple[pin.Model, pin.Data]:
        """Auxiliary model: a unit point mass at the tool point, nothing else (see module doc)."""
        aux = pin.Model(robot.model)
        for j in range(aux.njoints):
            aux.inertias[j] = pin.Inertia.Zero()
        frame = aux.frames[robot.ee_frame_id]
        aux.inertias[frame.parentJoint] = pin.Inertia(
            1.0, np.array(frame.placement.translation), np.zeros((3, 3))
        )
        return aux, aux.createData()

    def allocate(self) -> Linearisation:
        """A new, zeroed :class:`Linearisation` of this predictor's dimensions."""
        return Linearisation.allocate(
            self.n, self.m, self.horizon_steps, self.control_horizon_steps, self.n_substeps
        )

    @property
    def has_force_model(self) -> bool:
        """True if, for the current stage, a contact plane lies along the force direction."""
        return self._plane is not None

    @property
    def q0(self) -> FloatArray:
        """Measured joint positions of the current stage, rad, shape (n,) (read-only view)."""
        return self._q0_view

    @property
    def dq0(self) -> FloatArray:
        """Measured joint velocities of the current stage, rad/s, shape (n,) (read-only view)."""
        return self._dq0_view

    @property
    def initial_penetration_m(self) -> float:
        """phi0 of the last linearisation, m (-inf without a force model)."""
        return self._phi0

    @property
    def contact_stiffness_N_per_m(self) -> float:
        """K of the current stage's force model, N/m (the stage's, else the programme's K_fm)."""
        return self._stiffness

    def set_stage(self, stage: MPCStage) -> None:
        """Store the measured state of one MPC call (docs/mpc.md, "Prediction model").

        Finds the contact plane along ``d`` (:func:`find_contact_plane`). The force model's
        stiffness ``K`` is ``stage.contact_stiffness_N_per_m``, or the programme's K_fm if None.
        ``phi0`` is ``stage.initial_penetration_m``; if None, ``F0 . d / K`` in contact
        (``F0 . d > 0``, measured), else the model's ``penetration_m(p(q0))``. ``sigma(q0)`` and
        ``p(q0)`` are evaluated with state 0 of each :meth:`linearise` (``q_0 = q0`` for every
        U).

        The stage is not checked (the controller builds it correct by construction; see
        :func:`~vampc.controllers.mpc.problem.check_stage` for a stage built by hand).

        Args:
            stage: The MPC call's data.
        """
        self._q0[:] = stage.q0
        self._dq0[:] = stage.dq0
        self._s0[:] = stage.features_px
        d = np.asarray(stage.force_direction_world, dtype=np.float64)
        key = (self.environment, d.tobytes())  # bytes: -0.0 is not 0.0
        if key != self._direction_key:  # the plane along d, once per direction
            norm = float(np.sqrt(d @ d))
            if norm > 1e-12:
                direction = d / norm
                self._plane = find_contact_plane(self.environment, direction)
            else:
                self._plane = None
            if self._plane is not None:
                self._unit_direction = direction
            self._direction_key = key
        if self._plane is not None:
            self._direction[:] = self._unit_direction
            f0 = np.asarray(stage.force_world_N, dtype=np.float64)
            self._measured_normal_force_N = float(f0 @ self._direction)
        else:
            self._direction[:] = 0.0
            self._measured_normal_force_N = 0.0
        stiffness = stage.contact_stiffness_N_per_m
        self._stiffness = self.k_fm_N_per_m if stiffness is None else float(stiffness)
        phi0 = stage.initial_penetration_m
        self._given_phi0 = None if phi0 is None else float(phi0)
        self._stage_set = True

    def linearise(self, u_flat: FloatArray, out: Linearisation) -> Linearisation:
        """Evaluate the prediction at the guess ``U`` and its derivatives, into ``out``.

        The states of Eq. 23 (:func:`predict_states`), then one Pinocchio pass per predicted
        state (:meth:`_dynamics_and_frames`), the features, the force along ``d`` with its
        torque (:meth:`_force`) and the torque derivative (:meth:`_torque_jacobian`).
        ``u_flat`` is not checked (shape (N_c n,), from :meth:`allocate`'s dimensions).

        Args:
            u_flat: The guess U = (u_0, ..., u_{N_c-1}), rad/s^2, shape (N_c n,).
            out: Buffers to fill (from :meth:`allocate`).

        Returns:
            ``out``.

        Raises:
            ControllerError: If :meth:`set_stage` has not been called.
            CameraError: If a feature point is at or behind the camera at the measured state
                q0 (a predicted state's depth below ``min_depth_m`` is clamped, not refused).
        """
        if not self._stage_set:
            raise ControllerError("Predictor.linearise called before set_stage")
        mats = self.matrices
        out.u_flat[:] = u_flat
        np.matmul(mats.input_selection, u_flat, out=out.u_steps)
        predict_states(self._q0, self._dq0, u_flat, mats, q_out=out.q, dq_out=out.dq)  # Eq. 23
        self._dynamics_and_frames(out)
        self._features(out)
        self._force(u_flat, out)
        self._torque_jacobian(out)
        return out

    def _dynamics_and_frames(self, out: Linearisation) -> None:
        """One Pinocchio pass per predicted state: tau, dtau/dq, dtau/ddq, M, the tool's frame.

        RNEA derivatives (which leave the placements and joint Jacobians in the workspace) for
        the states 0 .. N_p - 1, the joint Jacobians for the last one; then the Jacobian and
        placement of the end effector (and of the points' frame and the camera mount, if they
        differ from it).
        """
        model, data = self._model, self._data
        n_p = self.horizon_steps
        q, dq, u_steps = out.q, out.dq, out.u_steps
        rnea_derivatives = pin.computeRNEADerivatives
        frame_jacobian = pin.getFrameJacobian
        frame_placement = pin.updateFramePlacement
        fid = self._ee_fid
        dtau_dq, dtau_dv, mass, tau = self._dtau_dq, self._dtau_dv, self._mass, out.tau
        ee_jac, ee_rot, ee_pos = self._ee_jac, self._ee_rot, out.ee_position_world
        extra = self._f_fid is not None or self._m_fid is not None
        rotation = self._ee_rotation_needed
        for i in range(n_p + 1):
            if i < n_p:
                d_q, d_v, d_a = rnea_derivatives(model, data, q[i], dq[i], u_steps[i])
                dtau_dq[i] = d_q
                dtau_dv[i] = d_v
                mass[i] = d_a
                tau[i] = data.tau
            else:
                pin.computeJointJacobians(model, data, q[i])
            ee_jac[i] = frame_jacobian(model, data, fid, _LWA)
            placement = frame_placement(model, data, fid)
            ee_pos[i] = placement.translation
            if rotation:
                ee_rot[i] = placement.rotation
            if extra:
                self._store_extra_frames(i)
        # The RNEA derivatives fill the upper triangle of M only: mirror it.
        if self.n == 2:  # one entry: a slice costs a third of the fancy index
            mass[:, 1, 0] = mass[:, 0, 1]
        else:
            li, lj = self._lower_i, self._lower_j
            mass[:, li, lj] = mass[:, lj, li]

    def _features(self, out: Linearisation) -> None:
        """Features ``s_i = s0 + sigma(q_i) - sigma(q0)`` and ``ds_i/dU = J_s(q_i) S_q,i``.

        docs/mpc.md; the feature model (Eq. 2, 5-6) batched over the predicted states, from the
        frames of :meth:`_dynamics_and_frames`.
        """
        if self._world_points:
            points_frame = None
        elif self._points_on_ee:
            points_frame = FrameStates(self._ee_rot, out.ee_position_world, self._ee_jac)
        else:
            points_frame = self._f_states
        # Eq. 2, 5-6; predicted depths below min_depth_m evaluated at it (docs/mpc.md).
        values = self.features.evaluate(points_frame, self._m_states, min_depth_m=self.min_depth_m)
        sigma, js = values.pixels_px, values.jacobian_px_per_rad
        depths, dz_dq = values.depths_m, values.depth_jacobian_m_per_rad
        assert js is not None and depths is not None and dz_dq is not None
        if not depths[0].min() > 0.0:  # the measured state: the real camera
            check_depths(depths[0])  # raises, naming the depths
        out.depth_m[:] = depths
        out.depth_clamped = values.depth_clamped
        np.matmul(dz_dq, self.matrices.q_from_u, out=out.ddepth_du)  # row 0: S_q,0 = 0
        out.s[0] = self._s0
        np.add(sigma[1:], self._s0 - sigma[0], out=out.s[1:])
        np.matmul(js, self.matrices.q_from_u, out=out.ds_du)  # row 0: S_q,0 = 0

    def _force(self, u_flat: FloatArray, out: Linearisation) -> None:
        """Force along d (Eq. 10 with K_M = K_D = 0) at the grid and the sub-steps, and J^T f.

        ``phi_i = phi0 + d . (p_i - p_0)``, ``F_i = K max(0, phi_i)`` (``phi0`` and ``K`` from
        :meth:`set_stage`); in contact, ``+ J^T f_i`` on the torques (Eq. 24) and its derivative
        on ``dtau/dq``.
        """
        plane = self._plane
        out.has_force_model = plane is not None
        out.contact_stiffness_N_per_m = self._stiffness
        if plane is None:
            self._phi0 = -np.inf
            out.phi[:] = -np.inf
            out.dphi_du[:] = 0.0
            out.force_N[:] = 0.0
            if self.n_substeps:
                self._substep_states(u_flat, out)
            out.substep_phi[:] = -np.inf
            out.substep_dphi_du[:] = 0.0
            out.substep_force_N[:] = 0.0
            return
        mats = self.matrices
        q, tau, dtau_dq = out.q, out.tau, self._dtau_dq
        ee_pos = out.ee_position_world
        d = self._direction
        k = self._stiffness
        self._phi0 = self._stage_penetration(plane, ee_pos[0])
        np.matmul(d, self._ee_jac[:, :3, :], out=self._jp_d)
        np.matmul(ee_pos, d, out=out.phi)
        out.phi += self._phi0 - out.phi[0]
        out.phi[0] = self._phi0
        np.matmul(self._jp_d[:, None, :], mats.q_from_u, out=out.dphi_du[:, None, :])
        np.maximum(out.phi, 0.0, out=out.force_N)
        out.force_N *= k
        if self.n_substeps:
            self._linearise_substeps(u_flat, out)
        n_p = self.horizon_steps
        force = out.force_N[:n_p]
        contact = (force > 0.0).nonzero()[0]
        if contact.size == 0:
            return
        jp_d = self._jp_d
        # Eq. 24: + J^T f_i with f_i = F_i d (0 out of contact).
        tau += force[:, None] * jp_d[:n_p]
        contact = contact[contact > 0]  # q_0 is fixed: its derivatives do not enter dtau/dU
        # d(J^T f)/dq at fixed f (auxiliary model, one pass per state in contact) ...
        aux_model, aux_data, gravity = self._aux_model, self._aux_data, self._aux_gravity
        gravity_derivatives = pin.computeGeneralizedGravityDerivatives
        for i in contact.tolist():
            gravity.linear = -float(force[i]) * d
            aux_model.gravity = gravity
            dtau_dq[i] += gravity_derivatives(aux_model, aux_data, q[i])
        # ... + J^T (df/dq), df/dq = K d d^T J, for all of them at once.
        jp_c = jp_d[contact]
        dtau_dq[contact] += k * (jp_c[:, :, None] * jp_c[:, None, :])

    def _stage_penetration(self, plane: ContactPlane, tool_position: FloatArray | None) -> float:
        """phi0 of the stage (:meth:`set_stage`), m: the stage's, else ``F0 . d / K`` in contact,
        else the plane's penetration at ``tool_position`` = p(q0) (None: computed here)."""
        if self._given_phi0 is not None:
            return self._given_phi0
        if self._measured_normal_force_N > 0.0:
            return self._measured_normal_force_N / self._stiffness
        if tool_position is None:
            model, data = self._model, self._data
            pin.forwardKinematics(model, data, self._q0)
            tool_position = pin.updateFramePlacement(model, data, self._ee_fid).translation
        return plane.penetration_m(tool_position)

    def _torque_jacobian(self, out: Linearisation) -> None:
        """``dtau_i/dU = dtau/dq S_q,i + dtau/ddq S_dq,i + M(q_i) E_i`` (Eq. 24 differentiated)."""
        mats = self.matrices
        n_p = self.horizon_steps
        np.matmul(self._dtau_dq, mats.q_from_u[:n_p], out=out.dtau_du)
        out.dtau_du += self._dtau_dv @ mats.dq_from_u[:n_p]
        out.dtau_du += self._mass @ mats.input_selection

    def _substep_states(self, u_flat: FloatArray, out: Linearisation) -> FloatArray:
        """q(tau_k) = q0 + tau_k dq0 + S_q(tau_k) U into ``out.substep_q`` (returned)."""
        q_sub = out.substep_q
        np.matmul(self.matrices.substep_q_from_u, u_flat, out=q_sub)
        q_sub += self._q0
        q_sub += self.matrices.substep_time_s[:, None] * self._dq0
        return q_sub

    def _linearise_substeps(self, u_flat: FloatArray, out: Linearisation) -> None:
        """Penetration at the force sub-steps and its derivative (after the grid states).

        ``phi(tau_k) = phi0 + d . (p(q(tau_k)) - p(q0))``, ``dphi/dU = d^T J(q(tau_k)) S_q(tau_k)``:
        one Pinocchio pass per sub-step (``computeFrameJacobian``, which runs the kinematics of
        the tool's chain, then its placement), batched NumPy for the rest.
        """
        mats = self.matrices
        model, data = self._model, self._data
        fid = self._ee_fid
        q_sub = self._substep_states(u_flat, out)
        jac, pos = self._sub_jac, self._sub_pos
        frame_jacobian = pin.computeFrameJacobian  # kinematics of the tool's chain only
        frame_placement = pin.updateFramePlacement
        for k in range(self.n_substeps):
            jac[k] = frame_jacobian(model, data, q_sub[k], fid, _LWA)
            pos[k] = frame_placement(model, data, fid).translation
        d = self._direction
        np.matmul(pos, d, out=out.substep_phi)
        out.substep_phi += self._phi0 - float(out.ee_position_world[0] @ d)
        np.matmul(d, jac[:, :3, :], out=self._sub_jp_d)
        np.matmul(
            self._sub_jp_d[:, None, :], mats.substep_q_from_u, out=out.substep_dphi_du[:, None, :]
        )
        np.maximum(out.substep_phi, 0.0, out=out.substep_force_N)
        out.substep_force_N *= self._stiffness

    def _store_extra_frames(self, i: int) -> None:
        """Placement and Jacobian of the points' frame and the camera mount at state i."""
        model, data = self._model, self._data
        if self._f_fid is not None:
            self._f_jac[i] = pin.getFrameJacobian(model, data, self._f_fid, _LWA)
            placement = pin.updateFramePlacement(model, data, self._f_fid)
            self._f_rot[i] = placement.rotation
            self._f_pos[i] = placement.translation
        if self._m_fid is not None:
            self._m_jac[i] = pin.getFrameJacobian(model, data, self._m_fid, _LWA)
            placement = pin.updateFramePlacement(model, data, self._m_fid)
            self._m_rot[i] = placement.rotation
            self._m_pos[i] = placement.translation
