"""An independent plant: the robot in MuJoCo, with MuJoCo's contact solver and Coulomb friction.

:class:`MujocoPlant` loads the URDF of a :class:`~vampc.model.robot.RobotModel` through
``mujoco.MjSpec`` and puts the scenario's contact planes into the MuJoCo model, so that a
controller can be checked against a physics engine other than its own model
(``simulation.engine: mujoco``). The controller sees the same :class:`PlantState` as from
:class:`~vampc.sim.plant.PinocchioPlant`.

The model:

- the URDF's links, inertias, joints, joint limits and ``<dynamics damping friction>`` (MuJoCo
  reads them as ``damping`` and ``frictionloss``); the links' visual and collision meshes are
  dropped (only the tool touches the environment); ``compiler.boundinertia`` admits point-mass
  links (the two-link arm); the joints the :class:`RobotModel` locked are removed from the spec,
  their bodies welded at the locked positions;
- the joint torque enters as ``qfrc_applied`` (the loop has saturated it; no clipping here);
- gravity of the robot model, timestep the plant step, MuJoCo's semi-implicit Euler integrator
  (``dq += dt ddq; q += dt dq``, as :class:`PinocchioPlant`; joint damping implicit);
- a sphere of radius :data:`TOOL_RADIUS_M` at the tool (end-effector frame origin) and, per
  contact plane, a MuJoCo plane shifted by that radius into the wall, so that contact begins
  when the tool point crosses the scenario's plane; one explicit contact pair per plane
  (elliptic friction cone, ``condim`` 1 without friction, 3 with it).

The contact parameters (docs/theory.md, "The MuJoCo plant"): for a soft contact of impedance
``d`` (``solimp = (d, d, ...)``, a constant) MuJoCo's normal force on one contact row solves
``F R = -k d r - b v - a``, ``R = (1 - d) / d A0`` (``A0``: the row's inverse inertia that MuJoCo
precomputes at ``qpos0``, ``body_invweight0`` of the tool body; ``r``: signed distance, ``v``:
its rate, ``a``: its acceleration). Hence ``F = K_S (-r) - K_D v - a / R`` with
``K_S = k d / R`` and ``K_D = b / R``: the negative ("direct") ``solref = (-k dmax^2, -b dmax)``
that gives the scenario's K_S and K_D is::

    solref = -(1 - d) A0 (K_S, K_D)

and the one difference from Eq. 10 is the inertial term ``a / R``, an added mass
``d / (1 - d) / A0`` (1 % of the tool body's reference mass for ``d`` = :data:`IMPEDANCE`).
Friction (``condim`` 3) is Coulomb's, regularised below a slip velocity
(:func:`friction_solref`, updated every step).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Sequence
from typing import TYPE_CHECKING

import mujoco
import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from vampc.errors import RobotModelError, SimulationError
from vampc.sim.plant import Plant, PlantState

if TYPE_CHECKING:
    from vampc.model.contact import Environment
    from vampc.model.robot import RobotModel

__all__ = [
    "FRICTION_DEADBEAT",
    "IMPEDANCE",
    "TOOL_RADIUS_M",
    "MujocoPlant",
    "contact_solref",
    "friction_solref",
]

FloatArray = NDArray[np.float64]

#: Radius of the tool's contact sphere, m (its centre is the end-effector frame origin).
TOOL_RADIUS_M = 0.005
#: Constant impedance d of the contacts (``solimp = (d, d, width, 0.5, 2)``): small, so that the
#: soft constraint acts as a spring-damper with an added mass of d / (1 - d) of the reference.
IMPEDANCE = 0.01
#: dt A0 c of the friction rows' viscous regularisation (:func:`friction_solref`).
FRICTION_DEADBEAT = 0.5
#: Lower bound on the links' mass (kg) and inertia (kg m^2): admits point-mass links.
_BOUND_INERTIA = 1e-10
_SITE = "vampc_tool"
_TOOL_GEOM = "vampc_tool"


def contact_solref(
    stiffness_N_per_m: float, damping_Ns_per_m: float, inverse_weight: float
) -> tuple[float, float]:
    """MuJoCo's direct ``solref`` that gives a contact stiffness K_S and damping K_D.

    Args:
        stiffness_N_per_m: K_S, N/m.
        damping_Ns_per_m: K_D, N s/m.
        inverse_weight: ``A0``, the contact row's precomputed inverse inertia, 1/kg
            (``body_invweight0`` of the tool body).

    Returns:
        ``(solref[0], solref[1]) = -(1 - d) A0 (K_S, K_D)`` for the impedance d =
        :data:`IMPEDANCE` (module docstring).
    """
    scale = (1.0 - IMPEDANCE) * inverse_weight
    return -scale * stiffness_N_per_m, -scale * damping_Ns_per_m


def friction_solref(
    stiffness_N_per_m: float, timestep_s: float, inverse_inertia: float, inverse_weight: float
) -> tuple[float, float]:
    """MuJoCo's direct ``solreffriction``: a stiff viscous regularisation of Coulomb friction.

    MuJoCo's friction rows have no position term: while sticking, the tangential force is
    ``F_t = -c v_t`` (the soft constraint's damping ``c = b / R``, ``v_t`` taken at the start of
    the step), on the friction cone ``|F_t| <= mu F_n`` once sliding. With the normal rows'
    ``solref`` the damping would be K_D (0.57 N s/m: a negligible drag, no Coulomb friction);
    here ``c = FRICTION_DEADBEAT / (dt A)`` with ``A`` the tool's largest inverse inertia at the
    current state, so that a sticking tool's tangential velocity shrinks by that fraction per
    step (stable for ``dt A c < 2``) and friction saturates at ``mu F_n`` above a slip
    velocity of ``mu F_n / c``. The plant updates it every step (:meth:`MujocoPlant.step`).

    Args:
        stiffness_N_per_m: K_S of the plane, N/m (only selects the direct format).
        timestep_s: The plant step dt, s.
        inverse_inertia: ``A``, the largest eigenvalue of ``J M^-1 J^T`` of the tool point, 1/kg.
        inverse_weight: ``A0``, MuJoCo's precomputed inverse inertia of the row, 1/kg.

    Returns:
        ``(solreffriction[0], solreffriction[1])``.
    """
    damping_Ns_per_m = FRICTION_DEADBEAT / (timestep_s * inverse_inertia)
    return contact_solref(max(stiffness_N_per_m, 1.0), damping_Ns_per_m, inverse_weight)


def _urdf_without_geometry(robot: RobotModel) -> str:
    """The robot's URDF text without its links' visual and collision elements."""
    if robot.urdf_path is None:
        raise RobotModelError("the MuJoCo plant needs a robot built from a URDF file")
    root = ET.parse(robot.urdf_path).getroot()
    for link in root.iter("link"):
        for tag in ("visual", "collision"):
            for element in link.findall(tag):
                link.remove(element)
    return ET.tostring(root, encoding="unicode")


def _quat_wxyz(rotation: FloatArray) -> FloatArray:
    """MuJoCo's (w, x, y, z) quaternion of a rotation matrix."""
    coeffs = pin.Quaternion(rotation).coeffs()  # (x, y, z, w)
    return np.array([coeffs[3], coeffs[0], coeffs[1], coeffs[2]])


def _lock_joints(spec: mujoco.MjSpec, robot: RobotModel) -> None:
    """Remove the joints the robot model locked, welding their bodies at the locked positions.

    A URDF joint sits at its child body's origin (MuJoCo's ``joint.pos`` is zero), so locking a
    hinge at ``q`` rotates the body by ``q`` about the axis and locking a slider moves it by
    ``q`` along the axis (both in the body frame).
    """
    active = set(robot.joint_names)
    locked = {joint.name for joint in spec.joints} - active
    for equality in list(spec.equalities):  # URDF <mimic> couplings of locked joints
        if {equality.name1, equality.name2} & locked:
            spec.delete(equality)
    for joint in list(spec.joints):
        if joint.name in active:
            continue
        value = float(np.atleast_1d(robot.locked_q.get(joint.name, 0.0))[0])
        body = joint.parent
        axis = np.asarray(joint.axis, dtype=float)
        axis = axis / np.linalg.norm(axis)
        rotation = np.zeros(9)
        mujoco.mju_quat2Mat(rotation, np.asarray(body.quat, dtype=float))
        if joint.type == mujoco.mjtJoint.mjJNT_HINGE:
            body.quat = _quat_wxyz(rotation.reshape(3, 3) @ pin.exp3(axis * value))
        elif joint.type == mujoco.mjtJoint.mjJNT_SLIDE:
            body.pos = np.asarray(body.pos, dtype=float) + rotation.reshape(3, 3) @ axis * value
        else:
            raise RobotModelError(
                f"the MuJoCo plant cannot lock joint {joint.name!r} (not a hinge or a slider)",
                source=robot.urdf_path,
            )
        spec.delete(joint)


class MujocoPlant(Plant):
    """The robot model's URDF in MuJoCo, with the contact planes as MuJoCo contacts.

    Args:
        robot: The plant's robot model: URDF, active joints and their order, locked joints,
            end-effector frame and gravity are taken from it.
        environment: The contact planes (K_S, K_D of each).
        friction: Coulomb friction coefficient of each plane (>= 0), in the order of
            ``environment.planes``; None: frictionless.
        timestep_s: MuJoCo's timestep, s (the plant step; :meth:`step` follows its ``dt_s``).

    Attributes:
        model: The compiled ``mujoco.MjModel``.
        data: Its ``mujoco.MjData``.
        n: Number of joints.
    """

    def __init__(
        self,
        robot: RobotModel,
        environment: Environment,
        *,
        friction: Sequence[float] | None = None,
        timestep_s: float = 1e-3,
    ) -> None:
        planes = environment.planes
        mu = [0.0] * len(planes) if friction is None else [float(f) for f in friction]
        if len(mu) != len(planes) or not all(np.isfinite(mu)) or min(mu, default=0.0) < 0.0:
            raise SimulationError(
                f"MujocoPlant: friction must be {len(planes)} coefficients >= 0, got {friction!r}"
            )
        self.n = int(robot.n)
        spec = mujoco.MjSpec.from_string(_urdf_without_geometry(robot))
        spec.compiler.boundinertia = _BOUND_INERTIA
        spec.compiler.boundmass = _BOUND_INERTIA
        spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
        spec.compiler.discardvisual = False  # keep the tool sphere (it collides by pairs only)
        spec.option.timestep = float(timestep_s)
        spec.option.gravity = robot.gravity_world
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
        spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        _lock_joints(spec, robot)

        # The tool: a site and a sphere at the end-effector frame, on the body of its joint.
        frame = robot.model.frames[robot.ee_frame_id]
        placement = frame.placement  # in the frame of its parent joint = the MuJoCo body's
        body = spec.joint(robot.model.names[frame.parentJoint]).parent
        body.add_site(name=_SITE, pos=placement.translation, quat=_quat_wxyz(placement.rotation))
        body.add_geom(
            name=_TOOL_GEOM,
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[TOOL_RADIUS_M, 0.0, 0.0],
            pos=placement.translation,
            contype=0,
            conaffinity=0,
        )
        bare = self._compile(spec)
        inverse_weight = float(bare.body_invweight0[bare.body(body.name).id, 0])
        for i, (plane, mu_i) in enumerate(zip(planes, mu, strict=True)):
            normal = np.asarray(plane.normal_world, dtype=float)
            quat = np.zeros(4)
            mujoco.mju_quatZ2Vec(quat, normal)  # MuJoCo planes face +z
            name = f"vampc_plane_{i}"
            spec.worldbody.add_geom(
                name=name,
                type=mujoco.mjtGeom.mjGEOM_PLANE,
                size=[0.0, 0.0, 1.0],  # infinite
                pos=np.asarray(plane.point_world, dtype=float) - TOOL_RADIUS_M * normal,
                quat=quat,
                contype=0,
                conaffinity=0,
            )
            spec.add_pair(
                geomname1=name,
                geomname2=_TOOL_GEOM,
                condim=3 if mu_i > 0.0 else 1,
                friction=[mu_i, mu_i, 0.0, 0.0, 0.0],
                solref=contact_solref(
                    plane.stiffness_N_per_m, plane.damping_Ns_per_m, inverse_weight
                ),
                solreffriction=friction_solref(
                    plane.stiffness_N_per_m, float(timestep_s), inverse_weight, inverse_weight
                ),
                solimp=[IMPEDANCE, IMPEDANCE, 0.001, 0.5, 2.0],
                margin=0.0,
                gap=0.0,
            )
        self.model = self._compile(spec)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._qpos = np.array([m.joint(j).qposadr[0] for j in robot.joint_names], dtype=int)
        self._qvel = np.array([m.joint(j).dofadr[0] for j in robot.joint_names], dtype=int)
        if m.nq != self.n or m.nv != self.n:
            raise RobotModelError(
                f"the MuJoCo model has nq = {m.nq}, nv = {m.nv}; the robot model has {self.n} "
                "joints",
                source=robot.urdf_path,
            )
        self._site = int(m.site(_SITE).id)
        self._inverse_weight = inverse_weight
        # (pair index = plane index, K_S) of the planes with friction.
        self._friction_pairs = [
            (i, plane.stiffness_N_per_m)
            for i, (plane, mu_i) in enumerate(zip(planes, mu, strict=True))
            if mu_i > 0.0
        ]
        self._jac = np.zeros((3, m.nv))
        self._m_inv_jt = np.zeros((3, m.nv))
        self._tool_geom = int(m.geom(_TOOL_GEOM).id)
        self._force6 = np.zeros(6)
        self._zero3 = np.zeros(3)
        self._state: PlantState | None = None

    @staticmethod
    def _compile(spec: mujoco.MjSpec) -> mujoco.MjModel:
        try:
            return spec.compile()
        except ValueError as e:
            raise RobotModelError(f"MuJoCo cannot compile the robot: {e}") from e

    @property
    def state(self) -> PlantState:
        if self._state is None:
            raise SimulationError("MujocoPlant: call reset() before reading the state")
        return self._state

    def reset(self, q0: ArrayLike, dq0: ArrayLike) -> PlantState:
        q = self._initial(q0, "q0")
        dq = self._initial(dq0, "dq0")
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self._qpos] = q
        d.qvel[self._qvel] = dq
        mujoco.mj_forward(m, d)  # the contact force at t = 0 under zero torque
        self._state = self._observe()
        return self._state

    def step(self, tau_Nm: FloatArray, dt_s: float) -> PlantState:
        if self._state is None:
            raise SimulationError("MujocoPlant: call reset() before step()")
        m, d = self.model, self.data
        if m.opt.timestep != dt_s:
            m.opt.timestep = dt_s
        d.qfrc_applied[self._qvel] = tau_Nm
        if self._friction_pairs:
            self._update_friction(dt_s)
        # mj_step2 reuses the position and velocity stages of the current state (computed by the
        # previous call), solves the contacts under tau and integrates (semi-implicit Euler).
        mujoco.mj_step2(m, d)
        # The new state's kinematics and contacts, and its contact force under the held torque.
        mujoco.mj_step1(m, d)
        mujoco.mj_forwardSkip(m, d, mujoco.mjtStage.mjSTAGE_VEL, 0)
        self._state = self._observe()
        return self._state

    def _update_friction(self, dt_s: float) -> None:
        """The friction rows' damping from the tool's inverse inertia at the current state
        (:func:`friction_solref`), for the contacts of the next state."""
        m, d = self.model, self.data
        mujoco.mj_jacSite(m, d, self._jac, None, self._site)
        self._m_inv_jt[:] = self._jac
        mujoco.mj_solveM(m, d, self._m_inv_jt, self._jac)  # M^-1 J^T, row by row
        inverse_inertia = float(np.linalg.eigvalsh(self._jac @ self._m_inv_jt.T)[-1])
        for pair, stiffness in self._friction_pairs:
            m.pair_solreffriction[pair] = friction_solref(
                stiffness, dt_s, inverse_inertia, self._inverse_weight
            )

    def _observe(self) -> PlantState:
        """Joint state, tool pose (the site) and the tool's contact force of the current data."""
        m, d = self.model, self.data
        q = d.qpos[self._qpos].copy()
        dq = d.qvel[self._qvel].copy()
        position = d.site_xpos[self._site].copy()
        rotation = d.site_xmat[self._site].reshape(3, 3).copy()
        force = self._zero3
        if d.ncon:
            force = np.zeros(3)
            for i in range(d.ncon):
                contact = d.contact[i]
                mujoco.mj_contactForce(m, d, i, self._force6)
                # The force of geom1 on geom2, contact frame (rows: normal, tangents) -> world.
                on_geom2 = contact.frame.reshape(3, 3).T @ self._force6[:3]
                force += on_geom2 if contact.geom1 == self._tool_geom else -on_geom2
        return PlantState(q, dq, position, rotation, force)

    def _initial(self, value: ArrayLike, name: str) -> FloatArray:
        arr = np.array(value, dtype=np.float64)
        if arr.shape != (self.n,) or not np.all(np.isfinite(arr)):
            raise SimulationError(
                f"MujocoPlant: {name} must be {self.n} finite values, got {np.asarray(value)!r}"
            )
        return arr
