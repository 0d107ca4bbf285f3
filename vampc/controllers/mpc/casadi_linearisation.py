"""The MPC's linearisation as one CasADi function of the plan (issue 10, item 3).

:class:`CasadiPredictor` is a :class:`~vampc.controllers.mpc.prediction.Predictor` whose
:meth:`~CasadiPredictor.linearise` evaluates every predicted state's features, tool position,
penetration, torques (Eq. 24 with ``J^T f``) and their exact derivatives in U with one call of a
CasADi SX function, in CasADi's virtual machine (no C compiler), through a
:class:`casadi.FunctionBuffer` that writes straight into the :class:`Linearisation` buffers.
The model is the one of the IPOPT reference (:mod:`vampc.controllers.mpc.casadi_model`, adam
on the same URDF); the derivatives are CasADi's automatic differentiation of it. The states
``q``, ``dq`` (Eq. 23) are NumPy's, bit for bit those of :class:`Predictor`; the rest agree with
it to rounding (1e-15 to 1e-12 relative; ``tests/test_mpc_casadi_linearisation.py``).

The controller uses it with ``sqp: {linearisation: casadi}``
(:class:`~vampc.controllers.mpc.problem.SQPSettings`; the default is ``pinocchio``): measured
on the development machine (docs/performance.md, "Lean RTI path") it is about three times faster
than the Pinocchio/NumPy linearisation on the two-link arm and 2.5 to 4.5 times slower on the
6-7 joint arms (the virtual machine's cost grows with the size of adam's expressions: about 5 k
instructions for the two-link programme, 141 k for the UR5's, 289 k for the Panda's).

Function layout: CasADi stores a dense (r, c) output column by column, which is the C-order
layout of a NumPy (c, r) array; each output is therefore built as the transpose of its
NumPy buffer's 2-D view, and bound to that buffer (its ``memoryview``, ``ndarray.data``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from vampc.controllers.mpc.casadi_model import (
    CasadiPointFeatures,
    CasadiRobotModel,
    check_same_inertias,
)
from vampc.controllers.mpc.prediction import Linearisation, Predictor, predict_states
from vampc.errors import ControllerError
from vampc.model.camera import check_depths

if TYPE_CHECKING:
    from vampc.controllers.mpc.problem import MPCProgramme
    from vampc.model.contact import Environment
    from vampc.model.features import PointFeatures
    from vampc.model.robot import RobotModel

__all__ = ["CasadiPredictor"]

FloatArray = NDArray[np.float64]

#: The function's inputs, in order.
_INPUTS = ("q0", "dq0", "u", "s0", "direction", "phi0", "stiffness")


class CasadiPredictor(Predictor):
    """:class:`Predictor` with the linearisation compiled into one CasADi SX function.

    Same interface, stage handling (:meth:`Predictor.set_stage`) and outputs as
    :class:`Predictor`; see the module docstring for what differs (only rounding).

    Args:
        robot: The controller's robot model (built from a URDF file).
        features: The controller's feature model.
        environment: The controller's environment model.
        programme: The programme.
        casadi_robot: The robot's CasADi model if the caller built it already (``sqp.
            linearisation: auto`` does, to compare its inertias), else None (built here).

    Raises:
        ControllerError: As :class:`Predictor`.
        RobotModelError: If the robot was not built from a URDF file (adam needs it).
        ControllerError: If the robot's inertias differ from its URDF's (scaled links).
    """

    def __init__(
        self,
        robot: RobotModel,
        features: PointFeatures,
        environment: Environment,
        programme: MPCProgramme,
        casadi_robot: CasadiRobotModel | None = None,
    ) -> None:
        super().__init__(robot, features, environment, programme)
        import casadi as cs

        if casadi_robot is None:
            casadi_robot = CasadiRobotModel.from_robot_model(robot)
        check_same_inertias(robot, casadi_robot, "sqp.linearisation 'casadi'")
        casadi_features = CasadiPointFeatures.from_point_features(
            features, casadi_robot, min_depth_m=self.min_depth_m
        )
        self.function = self._build(cs, casadi_robot, casadi_features)
        self._u_in = np.zeros(self.n_u)
        self._direction_in = np.zeros(3)
        self._phi0_in = np.zeros(1)
        self._stiffness_in = np.zeros(1)
        self._inputs = {
            "q0": self._q0,
            "dq0": self._dq0,
            "u": self._u_in,
            "s0": self._s0,
            "direction": self._direction_in,
            "phi0": self._phi0_in,
            "stiffness": self._stiffness_in,
        }
        self._evaluators: dict[int, tuple[Any, Any, Linearisation]] = {}

    def _build(self, cs: Any, robot: CasadiRobotModel, features: CasadiPointFeatures) -> Any:
        """The SX function ``(q0, dq0, U, s0, d, phi0, K) -> the linearisation's outputs``."""
        n, n_p, n_u = self.n, self.horizon_steps, self.n_u
        mats = self.matrices
        q0, dq0 = cs.SX.sym("q0", n), cs.SX.sym("dq0", n)
        u, s0 = cs.SX.sym("u", n_u), cs.SX.sym("s0", self.m)
        d, phi0, k = cs.SX.sym("direction", 3), cs.SX.sym("phi0"), cs.SX.sym("stiffness")

        def state(i: int) -> tuple[Any, Any]:
            # Eq. 23: q_i = q0 + i dt dq0 + S_q,i U, dq_i = dq0 + S_dq,i U.
            q = q0 + float(mats.step_time_s[i]) * dq0 + cs.DM(mats.q_from_u[i]) @ u
            return q, dq0 + cs.DM(mats.dq_from_u[i]) @ u

        def penetration(q: Any, p0: Any) -> Any:
            return phi0 + cs.dot(d, robot.ee_position(q) - p0)

        def force(phi: Any) -> Any:
            return cs.if_else(phi > 0.0, k * phi, 0.0)  # F = K max(0, phi), derivative 0 at 0

        states = [state(i) for i in range(n_p + 1)]
        p0 = robot.ee_position(q0)
        sigma0 = features.features(q0)
        pixels = [s0 + features.features(q) - sigma0 for q, _ in states[1:]]
        depths = [features.depths(q) for q, _ in states]
        positions = [robot.ee_position(q) for q, _ in states]
        phi = [phi0] + [penetration(q, p0) for q, _ in states[1:]]
        forces = [force(x) for x in phi]
        torques = []
        for i in range(n_p):
            q, dq = states[i]
            accel = cs.DM(mats.input_selection[i]) @ u
            jac = robot.ee_jacobian(q)  # (3, n), world-aligned linear
            # Eq. 24: tau_i = M u_i + C dq_i + G + J^T f_i, f_i = F_i d.
            torques.append(
                robot.mass_matrix(q) @ accel
                + robot.nonlinear_effects(q, dq)
                + forces[i] * (jac.T @ d)
            )
        sub_q = [
            q0 + float(mats.substep_time_s[j]) * dq0 + cs.DM(mats.substep_q_from_u[j]) @ u
            for j in range(self.n_substeps)
        ]
        sub_phi = [penetration(q, p0) for q in sub_q]
        sub_force = [force(x) for x in sub_phi]

        def column(items: list[Any]) -> Any:
            return cs.vertcat(*items) if items else cs.SX(0, 1)

        def rows_of(items: list[Any]) -> Any:
            """(len, size) NumPy layout: the (size, len) CasADi matrix."""
            return cs.horzcat(*items) if items else cs.SX(0, 0)

        def jacobian_rows(items: list[Any]) -> Any:
            """d(items stacked)/dU in the NumPy layout (rows, n_u): its transpose."""
            stacked = column(items)
            return cs.densify(cs.jacobian(stacked, u).T)

        phi_col, sub_phi_col = column(phi), column(sub_phi)
        outputs = {
            "s": cs.densify(rows_of(pixels)),  # out.s[1:]
            "ds_du": jacobian_rows(pixels),  # out.ds_du[1:]
            "depth": cs.densify(rows_of(depths)),  # out.depth_m
            "ddepth_du": jacobian_rows(depths[1:]),  # out.ddepth_du[1:]
            "ee_position_world": cs.densify(rows_of(positions)),
            "phi": cs.densify(phi_col),
            "dphi_du": jacobian_rows(phi),
            "force_N": cs.densify(column(forces)),
            "tau": cs.densify(rows_of(torques)),
            "dtau_du": jacobian_rows(torques),
            "substep_q": cs.densify(rows_of(sub_q)),
            "substep_phi": cs.densify(sub_phi_col),
            "substep_dphi_du": jacobian_rows(sub_phi),
            "substep_force_N": cs.densify(column(sub_force)),
        }
        self._output_names = tuple(outputs)
        return cs.Function(
            "mpc_linearisation",
            [q0, dq0, u, s0, d, phi0, k],
            list(outputs.values()),
            list(_INPUTS),
            list(outputs),
            {"cse": True},  # common subexpressions once: about 30 % fewer instructions
        )

    def _evaluator(self, out: Linearisation) -> tuple[Any, Any]:
        """A FunctionBuffer bound to the inputs and to ``out``'s buffers (one per ``out``)."""
        cached = self._evaluators.get(id(out))
        if cached is not None and cached[2] is out:
            return cached[0], cached[1]
        buffer, evaluate = self.function.buffer()
        for i, name in enumerate(_INPUTS):
            buffer.set_arg(i, self._inputs[name].data)
        out.ds_du[0] = 0.0  # S_q,0 = 0: never written
        out.ddepth_du[0] = 0.0
        targets = {
            "s": out.s[1:],
            "ds_du": out.ds_du[1:],
            "depth": out.depth_m,
            "ddepth_du": out.ddepth_du[1:],
            "ee_position_world": out.ee_position_world,
            "phi": out.phi,
            "dphi_du": out.dphi_du,
            "force_N": out.force_N,
            "tau": out.tau,
            "dtau_du": out.dtau_du,
            "substep_q": out.substep_q,
            "substep_phi": out.substep_phi,
            "substep_dphi_du": out.substep_dphi_du,
            "substep_force_N": out.substep_force_N,
        }
        for i, name in enumerate(self._output_names):
            target = targets[name]
            if not target.flags.c_contiguous or target.size != self.function.nnz_out(i):
                raise ControllerError(f"CasadiPredictor: buffer {name} does not fit the function")
            if target.size:
                buffer.set_res(i, target.reshape(-1).data)
        self._evaluators[id(out)] = (buffer, evaluate, out)
        return buffer, evaluate

    def linearise(self, u_flat: FloatArray, out: Linearisation) -> Linearisation:
        """:meth:`Predictor.linearise` by one evaluation of :attr:`function`, into ``out``.

        Raises:
            ControllerError: If :meth:`set_stage` has not been called, or the evaluation fails.
            CameraError: If a feature point is at or behind the camera at the measured state
                q0 (a predicted depth below ``min_depth_m`` is clamped in the pixels).
        """
        if not self._stage_set:
            raise ControllerError("Predictor.linearise called before set_stage")
        mats = self.matrices
        out.u_flat[:] = u_flat
        np.matmul(mats.input_selection, u_flat, out=out.u_steps)
        predict_states(self._q0, self._dq0, u_flat, mats, q_out=out.q, dq_out=out.dq)  # Eq. 23
        plane = self._plane
        out.has_force_model = plane is not None
        out.contact_stiffness_N_per_m = self._stiffness
        self._u_in[:] = u_flat
        if plane is None:
            self._phi0 = -np.inf
            self._direction_in[:] = 0.0
            self._phi0_in[0] = 0.0
            self._stiffness_in[0] = 0.0
        else:
            self._phi0 = self._stage_penetration(plane, None)
            self._direction_in[:] = self._direction
            self._phi0_in[0] = self._phi0
            self._stiffness_in[0] = self._stiffness
        buffer, evaluate = self._evaluator(out)
        evaluate()
        if buffer.ret() != 0:
            raise ControllerError(f"CasadiPredictor: evaluation failed (code {buffer.ret()})")
        depths = out.depth_m
        if not depths[0].min() > 0.0:  # the measured state: the real camera
            check_depths(depths[0])  # raises, naming the depths
        if not np.all(np.isfinite(depths)):
            check_depths(depths.reshape(-1))  # raises, naming the depths
        out.depth_clamped = bool(depths.min() < self.min_depth_m)
        out.s[0] = self._s0
        if plane is None:
            out.phi[:] = -np.inf
            out.dphi_du[:] = 0.0
            out.force_N[:] = 0.0
            out.substep_phi[:] = -np.inf
            out.substep_dphi_du[:] = 0.0
            out.substep_force_N[:] = 0.0
        return out
