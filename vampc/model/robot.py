"""Rigid-body model of the manipulator: kinematics and dynamics via Pinocchio (Eq. 1, Eq. 29).

:class:`RobotModel` wraps a fixed-base :class:`pinocchio.Model` built from a URDF and exposes
the quantities of the joint-space dynamics (Eq. 1 / Eq. 29)::

    M(q) ddq + C(q, dq) dq + G(q) + J(q)^T f_ee = tau

where ``f_ee`` is the force the end effector exerts **on the environment**, in the world frame, in
N, and ``J`` is the linear (3 x n), world-aligned Jacobian of the end-effector frame origin.

Conventions:

- Joint-space arrays are 1-D ``float64`` arrays of length ``n = nq = nv``; only 1-DoF joints
  (revolute, prismatic) are supported.
- Frame Jacobians, velocities and accelerations are expressed ``LOCAL_WORLD_ALIGNED``: at the
  frame origin, with axes parallel to the world frame, stacked as ``[linear; angular]``.
- "Drift" terms are classical (not spatial) accelerations at ``ddq = 0``, i.e. ``Jdot(q, dq) dq``.

Thread safety: every :class:`RobotModel` owns one :class:`pinocchio.Data` workspace that all its
methods write into, so a :class:`RobotModel` must not be used from several threads at once (make
one per thread instead). Every method returns fresh arrays that do not alias that workspace.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from vampc.errors import RobotModelError
from vampc.model.urdf import build_model_quietly, validate_urdf

__all__ = [
    "SUPPORTED_EXAMPLE_ROBOTS",
    "JointLimits",
    "RobotModel",
    "example_robot_data_urdf",
]

ArrayLike = npt.ArrayLike
FloatArray = npt.NDArray[np.float64]
Frame = str | int

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_LIMIT_KEYS = (
    "position_lower_rad",
    "position_upper_rad",
    "velocity_limit_rad_s",
    "torque_limit_Nm",
)
# Pinocchio stores "no limit" as +-max double; anything this large is treated as infinite.
_HUGE = 1e300
_MAX_LISTED_FRAMES = 20


@dataclass(frozen=True)
class _ExampleRobot:
    urdf: str  # relative to .../share/example-robot-data/robots
    ee_frame: str
    active_joints: tuple[str, ...] | None


_EXAMPLE_ROBOTS: dict[str, _ExampleRobot] = {
    "ur5": _ExampleRobot("ur_description/urdf/ur5_robot.urdf", "tool0", None),
    "panda": _ExampleRobot(
        "panda_description/urdf/panda.urdf",
        "panda_hand",
        tuple(f"panda_joint{i}" for i in range(1, 8)),
    ),
}

#: Names accepted by :meth:`RobotModel.from_example_robot_data`.
SUPPORTED_EXAMPLE_ROBOTS: tuple[str, ...] = tuple(sorted(_EXAMPLE_ROBOTS))


# --------------------------------------------------------------------------------------------
# Joint limits
# --------------------------------------------------------------------------------------------


def _readonly(values: ArrayLike) -> FloatArray:
    array = np.array(values, dtype=np.float64)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class JointLimits:
    """Per-joint limits of a robot, arrays of shape ``(n,)`` (read-only copies).

    Infinite values mean "no limit". When read from a URDF, a velocity or effort limit that is zero
    or absent becomes ``+inf``.

    Attributes:
        position_lower_rad: Lower joint position limits, in rad (m for prismatic joints).
        position_upper_rad: Upper joint position limits, in rad (m for prismatic joints).
        velocity_limit_rad_s: Symmetric joint velocity limits ``|dq| <= v``, in rad/s (m/s).
        torque_limit_Nm: Symmetric actuator torque limits ``|tau| <= t``, in Nm (N).

    Raises:
        RobotModelError: If the arrays are not 1-D of one common length, if a lower limit exceeds
            its upper limit, or if a velocity or torque limit is not positive (NaN included).
    """

    position_lower_rad: FloatArray
    position_upper_rad: FloatArray
    velocity_limit_rad_s: FloatArray
    torque_limit_Nm: FloatArray

    def __post_init__(self) -> None:
        arrays = {key: _readonly(getattr(self, key)) for key in _LIMIT_KEYS}
        n = arrays["position_lower_rad"].shape
        for key, array in arrays.items():
            if array.ndim != 1 or array.shape != n:
                shapes = {k: a.shape for k, a in arrays.items()}
                raise RobotModelError(
                    f"joint limits must be 1-D arrays of one common length, got {shapes}"
                )
            if np.isnan(array).any():
                raise RobotModelError(
                    f"joint limit '{key}' contains NaN: {array}", argument=f"limits.{key}"
                )
            object.__setattr__(self, key, array)
        if np.any(arrays["position_lower_rad"] > arrays["position_upper_rad"]):
            raise RobotModelError(
                "position_lower_rad must not exceed position_upper_rad, got "
                f"{arrays['position_lower_rad']} > {arrays['position_upper_rad']}",
                argument="limits.position_lower_rad",
            )
        for key in ("velocity_limit_rad_s", "torque_limit_Nm"):
            if np.any(arrays[key] <= 0.0):
                raise RobotModelError(
                    f"'{key}' must be positive, got {arrays[key]}", argument=f"limits.{key}"
                )

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.position_lower_rad.shape[0])

    @classmethod
    def from_model(cls, model: pin.Model) -> JointLimits:
        """Read the limits stored in a Pinocchio model (i.e. from its URDF).

        Zero velocity or effort limits (URDF attribute absent or 0) become ``+inf``; position limits
        of magnitude ``>= 1e300`` (Pinocchio's "unbounded") become ``+-inf``.

        Args:
            model: A model with ``nq == nv``.

        Returns:
            The limits, arrays of shape ``(model.nv,)``.
        """
        lower = np.array(model.lowerPositionLimit, dtype=np.float64)
        upper = np.array(model.upperPositionLimit, dtype=np.float64)
        lower[lower <= -_HUGE] = -np.inf
        upper[upper >= _HUGE] = np.inf
        velocity = np.array(model.velocityLimit, dtype=np.float64)
        effort = np.array(model.effortLimit, dtype=np.float64)
        velocity[(velocity <= 0.0) | (velocity >= _HUGE)] = np.inf
        effort[(effort <= 0.0) | (effort >= _HUGE)] = np.inf
        return cls(lower, upper, velocity, effort)

    def with_overrides(
        self, overrides: Mapping[str, ArrayLike] | None, *, source: str | Path | None = None
    ) -> JointLimits:
        """Return a copy with some limits replaced.

        Args:
            overrides: Mapping with any of the keys ``position_lower_rad``, ``position_upper_rad``,
                ``velocity_limit_rad_s``, ``torque_limit_Nm``; each value is a scalar (applied to
                every joint) or a sequence of length ``n``. ``None`` or empty: no change.
            source: File or robot name for error messages.

        Returns:
            The new limits.

        Raises:
            RobotModelError: On an unknown key, a value of the wrong length, or inconsistent
                limits.
        """
        if not overrides:
            return self
        unknown = sorted(set(overrides) - set(_LIMIT_KEYS))
        if unknown:
            raise RobotModelError(
                f"unknown joint limit key(s) {unknown}; expected any of {list(_LIMIT_KEYS)}",
                source=source,
                argument="limits",
            )
        values = {key: np.array(getattr(self, key)) for key in _LIMIT_KEYS}
        for key, value in overrides.items():
            try:
                array = np.asarray(value, dtype=np.float64)
            except (TypeError, ValueError) as e:
                raise RobotModelError(
                    f"joint limit '{key}' must be a number or a sequence of {self.n} numbers, "
                    f"got {value!r}",
                    source=source,
                    argument=f"limits.{key}",
                ) from e
            if array.ndim == 0:
                array = np.full(self.n, float(array))
            elif array.shape != (self.n,):
                raise RobotModelError(
                    f"joint limit '{key}' must be a scalar or have length {self.n}, "
                    f"got shape {array.shape}",
                    source=source,
                    argument=f"limits.{key}",
                )
            values[key] = array
        try:
            return JointLimits(**values)
        except RobotModelError as e:
            argument = e.argument
            if argument == "limits.position_lower_rad" and "position_lower_rad" not in overrides:
                argument = "limits.position_upper_rad"  # the override that crossed the other
            raise RobotModelError(e.reason, source=source, argument=argument) from e


# --------------------------------------------------------------------------------------------
# example-robot-data
# --------------------------------------------------------------------------------------------


#: The PyPI distribution that ships the robots (a cmeel wheel: data files, no Python module).
_EXAMPLE_ROBOT_DATA_DISTRIBUTION = "example-robot-data"
#: Where that distribution installs its ``share`` folder (relative to its install location).
_EXAMPLE_ROBOT_DATA_SHARE = "cmeel.prefix/share"


@functools.lru_cache(maxsize=1)
def _example_robot_data_share() -> Path:
    """The installed ``share`` folder that holds ``example-robot-data/robots``.

    Located through the distribution's own install record (``importlib.metadata``): the
    example-robot-data 6.0.0 wheel ships the URDFs as data files only, without the
    ``example_robot_data`` Python module (``getModelPath``/``load``) of the robotpkg/conda builds.
    """
    try:
        distribution = metadata.distribution(_EXAMPLE_ROBOT_DATA_DISTRIBUTION)
    except metadata.PackageNotFoundError as e:
        raise RobotModelError(
            "example-robot-data is not installed; install it with `pip install example-robot-data`"
        ) from e
    share = Path(str(distribution.locate_file(_EXAMPLE_ROBOT_DATA_SHARE)))
    if not (share / "example-robot-data" / "robots").is_dir():
        raise RobotModelError(
            "example-robot-data is installed but has no share/example-robot-data/robots folder",
            source=share,
        )
    return share


def _example_robot(name: str) -> _ExampleRobot:
    key = name.strip().lower()
    if key not in _EXAMPLE_ROBOTS:
        raise RobotModelError(
            f"unknown example robot {name!r}; supported: {', '.join(SUPPORTED_EXAMPLE_ROBOTS)}",
            source=name,
        )
    return _EXAMPLE_ROBOTS[key]


def example_robot_data_urdf(name: str) -> tuple[Path, list[str]]:
    """Locate the URDF of an example-robot-data robot.

    Args:
        name: One of :data:`SUPPORTED_EXAMPLE_ROBOTS` (case-insensitive), e.g. ``"ur5"``.

    Returns:
        ``(urdf_path, package_dirs)``: the URDF file and the folders against which its
        ``package://`` mesh URIs resolve (pass them to ``pinocchio.buildGeomFromUrdf``).

    Raises:
        RobotModelError: If the name is unknown, or example-robot-data or the URDF is missing.
    """
    robot = _example_robot(name)
    share = _example_robot_data_share()
    urdf_path = share / "example-robot-data" / "robots" / robot.urdf
    if not urdf_path.is_file():
        raise RobotModelError("URDF not found in example-robot-data", source=urdf_path)
    return urdf_path, [str(share)]


# --------------------------------------------------------------------------------------------
# Robot model
# --------------------------------------------------------------------------------------------


def _frame_names(model: pin.Model) -> list[str]:
    return [frame.name for frame in model.frames]


def _listed_frames(model: pin.Model) -> str:
    names = _frame_names(model)
    listed = ", ".join(names[:_MAX_LISTED_FRAMES])
    if len(names) > _MAX_LISTED_FRAMES:
        listed += f", ... ({len(names) - _MAX_LISTED_FRAMES} more)"
    return listed


class RobotModel:
    """Kinematics and dynamics of a fixed-base manipulator with 1-DoF joints (Eq. 1, Eq. 29).

    Build one with :meth:`from_urdf` or :meth:`from_example_robot_data`. All methods take joint
    arrays of shape ``(n,)`` and raise :class:`~vampc.errors.RobotModelError` on a wrong shape.

    Not thread-safe: the instance keeps one :class:`pinocchio.Data` workspace (``self.data``) that
    every method overwrites.

    Attributes:
        model: The Pinocchio model, reduced to the active joints, with gravity set.
        data: The Pinocchio workspace of ``model``.
        n: Number of degrees of freedom (``nq == nv == n``).
        joint_names: Names of the active joints, in joint-array order.
        ee_frame: Name of the end-effector frame.
        ee_frame_id: Pinocchio frame id of ``ee_frame``.
        limits: Joint limits (from the URDF, possibly overridden).
        gravity_world: Gravity acceleration in the world frame, in m/s^2, shape ``(3,)``.
        urdf_path: The URDF the model was built from, if any.
        package_dirs: Folders against which the URDF's ``package://`` URIs resolve, if known.
    """

    def __init__(
        self,
        model: pin.Model,
        ee_frame: str,
        *,
        limits: JointLimits | Mapping[str, ArrayLike] | None = None,
        urdf_path: str | Path | None = None,
        package_dirs: Sequence[str | Path] | None = None,
        locked_q: Mapping[str, float | Sequence[float]] | None = None,
    ) -> None:
        """Wrap an existing Pinocchio model (gravity is taken from ``model.gravity``).

        Args:
            model: Fixed-base model whose joints all have ``nq == nv == 1``.
            ee_frame: Name of the end-effector frame.
            limits: Either complete :class:`JointLimits`, or a mapping of overrides applied to the
                limits stored in ``model`` (see :meth:`JointLimits.with_overrides`).
            urdf_path: Source file, for error messages and visualisation.
            package_dirs: Mesh package folders, for visualisation.
            locked_q: Positions of the joints locked out of the URDF (name -> value), kept so
                that other models of the same robot (CasADi, visualisation) can match it;
                locked joints not named here sit at their neutral position.

        Raises:
            RobotModelError: If a joint is not 1-DoF, the frame is unknown or the limits are bad.
        """
        self.urdf_path = None if urdf_path is None else Path(urdf_path)
        self.package_dirs = [str(p) for p in package_dirs] if package_dirs else []
        self.locked_q: dict[str, float | Sequence[float]] = dict(locked_q or {})
        source = self._source = self.urdf_path
        bad = [
            f"{model.names[i]} ({model.joints[i].shortname()}, nq={model.joints[i].nq}, "
            f"nv={model.joints[i].nv})"
            for i in range(1, model.njoints)
            if model.joints[i].nq != 1 or model.joints[i].nv != 1
        ]
        if bad or model.nq != model.nv:
            raise RobotModelError(
                "only 1-DoF revolute/prismatic joints are supported (nq == nv); unsupported "
                f"joint(s): {', '.join(bad)}. Lock them with active_joints, or use limited "
                "'revolute' joints instead of 'continuous' ones",
                source=source,
                argument="active_joints",
            )
        self.model = model
        self.data = model.createData()
        self.n: int = int(model.nv)
        self.joint_names: tuple[str, ...] = tuple(model.names[1:])
        if not model.existFrame(ee_frame):
            raise RobotModelError(
                f"unknown end-effector frame {ee_frame!r}; available frames: "
                f"{_listed_frames(model)}",
                source=source,
                argument="ee_frame",
            )
        self.ee_frame: str = ee_frame
        self.ee_frame_id: int = int(model.getFrameId(ee_frame))
        if isinstance(limits, JointLimits):
            if limits.n != self.n:
                raise RobotModelError(
                    f"limits are for {limits.n} joints, the model has {self.n}",
                    source=source,
                    argument="limits",
                )
            self.limits = limits
        else:
            try:
                from_urdf = JointLimits.from_model(model)
            except RobotModelError as e:
                raise RobotModelError(
                    f"the URDF's joint limits are inconsistent: {e}",
                    source=source,
                    argument="urdf_path",
                ) from e
            self.limits = from_urdf.with_overrides(limits, source=source)
        self._zeros = np.zeros(self.n)

    # ---------------------------------------------------------------- construction

    @classmethod
    def from_urdf(
        cls,
        urdf_path: str | Path,
        ee_frame: str,
        *,
        package_dirs: str | Path | Sequence[str | Path] | None = None,
        gravity_world: ArrayLike = (0.0, 0.0, -9.81),
        active_joints: Sequence[str] | None = None,
        locked_q: Mapping[str, float | Sequence[float]] | None = None,
        limits: Mapping[str, ArrayLike] | None = None,
    ) -> RobotModel:
        """Build a fixed-base model from a URDF (kinematic/dynamic model only, no geometry).

        The file is checked in Python first (:func:`vampc.model.urdf.validate_urdf`: XML, tree,
        joint types and limits, masses and inertias, mesh files), then parsed by Pinocchio with
        urdfdom's printed output captured (:func:`vampc.model.urdf.build_model_quietly`).

        Args:
            urdf_path: Path of the URDF file.
            ee_frame: Name of the end-effector frame (a link or fixed-joint frame).
            package_dirs: Folder(s) for ``package://`` URIs; only stored, for visualisation.
            gravity_world: Gravity acceleration in the world frame, in m/s^2.
            active_joints: Names of the joints to keep; all others are locked (removed with
                ``pinocchio.buildReducedModel``). ``None``: keep all joints.
            locked_q: Positions of locked joints, name -> value (rad or m; a sequence for
                multi-coordinate joints). Unlisted locked joints sit at the neutral configuration.
            limits: Overrides of the URDF limits, keys ``position_lower_rad``,
                ``position_upper_rad``, ``velocity_limit_rad_s``, ``torque_limit_Nm``, each a
                scalar or a sequence of length ``n``. URDF velocity/effort limits that are zero or
                absent become ``+inf``.

        Returns:
            The robot model.

        Raises:
            RobotModelError: If the file is missing or fails the URDF checks, a joint or frame
                name is unknown, a remaining joint is not 1-DoF (continuous, floating, ...), or
                the limits or the gravity vector are malformed. The message names the file;
                ``argument`` names the argument at fault (``urdf_path``, ``ee_frame``, ...).
        """
        path = Path(urdf_path)
        if not path.is_file():
            raise RobotModelError("URDF file not found", source=path, argument="urdf_path")
        try:
            gravity = np.asarray(gravity_world, dtype=np.float64)
        except (TypeError, ValueError):
            gravity = np.full(1, np.nan)
        if gravity.shape != (3,) or not np.all(np.isfinite(gravity)):
            raise RobotModelError(
                f"gravity_world must be 3 finite numbers, got {gravity_world!r}",
                source=path,
                argument="gravity_world",
            )
        if package_dirs is None:
            dirs: list[str | Path] = []
        elif isinstance(package_dirs, str | Path):
            dirs = [package_dirs]
        else:
            dirs = list(package_dirs)
        if isinstance(active_joints, str):
            active_joints = [active_joints]

        # The URDF is checked in Python first (one message per problem, naming the link or
        # joint); Pinocchio's parse then cannot print (urdfdom's output becomes the error).
        validate_urdf(path, active_joints=active_joints, package_dirs=dirs)
        full = build_model_quietly(path)

        model = cls._reduce(full, path, active_joints, locked_q)
        model.gravity = pin.Motion(gravity, np.zeros(3))
        return cls(
            model, ee_frame, limits=limits, urdf_path=path, package_dirs=dirs, locked_q=locked_q
        )

    @staticmethod
    def _reduce(
        full: pin.Model,
        path: Path,
        active_joints: Sequence[str] | None,
        locked_q: Mapping[str, float | Sequence[float]] | None,
    ) -> pin.Model:
        """Lock every joint not in ``active_joints`` at ``locked_q`` (default: neutral)."""
        all_joints = list(full.names[1:])
        if active_joints is None:
            if locked_q:
                raise RobotModelError(
                    f"locked_q names {sorted(locked_q)} but no joint is locked "
                    "(active_joints is None)",
                    source=path,
                    argument="locked_q",
                )
            return full
        if isinstance(active_joints, str):
            active_joints = [active_joints]
        unknown = [name for name in active_joints if name not in all_joints]
        if unknown:
            raise RobotModelError(
                f"unknown joint(s) {unknown} in active_joints; joints: {', '.join(all_joints)}",
                source=path,
                argument="active_joints",
            )
        locked = [name for name in all_joints if name not in set(active_joints)]
        q_ref = pin.neutral(full)
        for name, value in (locked_q or {}).items():
            if name not in locked:
                what = "an active joint" if name in all_joints else "an unknown joint"
                raise RobotModelError(
                    f"locked_q names {what} {name!r}; locked joints: {', '.join(locked)}",
                    source=path,
                    argument="locked_q",
                )
            joint = full.joints[full.getJointId(name)]
            array = np.atleast_1d(np.asarray(value, dtype=np.float64))
            if array.shape != (joint.nq,):
                raise RobotModelError(
                    f"locked_q[{name!r}] must have {joint.nq} value(s), got {value!r}",
                    source=path,
                    argument="locked_q",
                )
            q_ref[joint.idx_q : joint.idx_q + joint.nq] = array
        if not locked:
            return full
        ids = [int(full.getJointId(name)) for name in locked]
        return pin.buildReducedModel(full, ids, q_ref)

    @classmethod
    def from_example_robot_data(
        cls, name: str, ee_frame: str | None = None, **kwargs: Any
    ) -> RobotModel:
        """Build one of the robots shipped by the ``example-robot-data`` package.

        ``"ur5"``: ``ur_description/urdf/ur5_robot.urdf``, default end effector ``tool0``.
        ``"panda"``: ``panda_description/urdf/panda.urdf``, default end effector ``panda_hand``;
        by default only the 7 arm joints are active, the two fingers are locked (closed).

        Args:
            name: One of :data:`SUPPORTED_EXAMPLE_ROBOTS` (case-insensitive).
            ee_frame: End-effector frame; ``None`` picks the robot's default.
            **kwargs: Keyword arguments of :meth:`from_urdf` (``gravity_world``,
                ``active_joints``, ``locked_q``, ``limits``, ``package_dirs``).

        Returns:
            The robot model.

        Raises:
            RobotModelError: If the name is unknown (the message lists the supported ones), or as
                :meth:`from_urdf`.
        """
        robot = _example_robot(name)
        urdf_path, package_dirs = example_robot_data_urdf(name)
        kwargs.setdefault("package_dirs", package_dirs)
        kwargs.setdefault("active_joints", robot.active_joints)
        return cls.from_urdf(urdf_path, ee_frame or robot.ee_frame, **kwargs)

    # ---------------------------------------------------------------- helpers

    @property
    def nq(self) -> int:
        """Number of configuration coordinates (equal to :attr:`n`)."""
        return self.n

    @property
    def nv(self) -> int:
        """Number of velocity coordinates (equal to :attr:`n`)."""
        return self.n

    @property
    def gravity_world(self) -> FloatArray:
        """Gravity acceleration in the world frame, in m/s^2, shape ``(3,)``."""
        return np.array(self.model.gravity.linear, dtype=np.float64)

    def __repr__(self) -> str:
        source = f", urdf={str(self.urdf_path)!r}" if self.urdf_path else ""
        return f"RobotModel(n={self.n}, ee_frame={self.ee_frame!r}{source})"

    def _vector(self, value: ArrayLike, name: str, size: int | None = None) -> FloatArray:
        size = self.n if size is None else size
        try:
            array = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise RobotModelError(f"{name} must be a numeric array of shape ({size},)") from e
        if array.shape != (size,):
            raise RobotModelError(f"{name} must have shape ({size},), got {array.shape}")
        return array

    def frame_id(self, name: Frame) -> int:
        """Pinocchio id of a frame.

        Args:
            name: Frame name, or an id (returned unchanged after a range check).

        Returns:
            The frame id.

        Raises:
            RobotModelError: If the frame does not exist; the message lists the frames.
        """
        if isinstance(name, bool):
            raise RobotModelError(f"frame must be a name or an integer id, got {name!r}")
        if isinstance(name, int | np.integer):
            if not 0 <= int(name) < self.model.nframes:
                raise RobotModelError(
                    f"frame id {int(name)} out of range [0, {self.model.nframes})",
                    source=self._source,
                )
            return int(name)
        if not isinstance(name, str) or not self.model.existFrame(name):
            raise RobotModelError(
                f"unknown frame {name!r}; available frames: {_listed_frames(self.model)}",
                source=self._source,
            )
        return int(self.model.getFrameId(name))

    def integrate(self, q: ArrayLike, dq: ArrayLike, dt: float) -> FloatArray:
        """Integrate a constant joint velocity: ``q + dq dt`` (valid for 1-DoF joints).

        Args:
            q: Joint positions, rad, shape ``(n,)``.
            dq: Joint velocities, rad/s, shape ``(n,)``.
            dt: Time step, s.

        Returns:
            New joint positions, rad, shape ``(n,)``.
        """
        return self._vector(q, "q") + self._vector(dq, "dq") * float(dt)

    def random_configuration(self, rng: np.random.Generator) -> FloatArray:
        """Draw joint positions uniformly within the position limits.

        Infinite limits are replaced by ``-pi`` (lower) and ``+pi`` (upper), widened if needed so
        that the interval is not empty.

        Args:
            rng: Random generator, e.g. ``numpy.random.default_rng(0)``.

        Returns:
            Joint positions, rad, shape ``(n,)``.
        """
        lower, upper = self.limits.position_lower_rad, self.limits.position_upper_rad
        upper = np.where(np.isfinite(upper), upper, np.maximum(np.pi, lower))
        lower = np.where(np.isfinite(lower), lower, np.minimum(-np.pi, upper))
        return rng.uniform(lower, upper)

    # ---------------------------------------------------------------- dynamics (Eq. 1)

    def mass_matrix(self, q: ArrayLike) -> FloatArray:
        """Joint-space inertia matrix ``M(q)`` (Eq. 1, Eq. 29), symmetric, shape ``(n, n)``.

        Args:
            q: Joint positions, rad, shape ``(n,)``.

        Returns:
            ``M(q)``, in kg m^2.
        """
        upper = np.triu(pin.crba(self.model, self.data, self._vector(q, "q")))
        return upper + np.triu(upper, 1).T

    def nonlinear_effects(self, q: ArrayLike, dq: ArrayLike) -> FloatArray:
        """Coriolis, centrifugal and gravity torques ``C(q, dq) dq + G(q)`` (Eq. 1).

        Args:
            q: Joint positions, rad, shape ``(n,)``.
            dq: Joint velocities, rad/s, shape ``(n,)``.

        Returns:
            Torques, Nm, shape ``(n,)``.
        """
        q, dq = self._vector(q, "q"), self._vector(dq, "dq")
        return np.array(pin.nonLinearEffects(self.model, self.data, q, dq))

    def gravity_torque(self, q: ArrayLike) -> FloatArray:
        """Gravity torques ``G(q)`` (Eq. 1, Eq. 29).

        Args:
            q: Joint positions, rad, shape ``(n,)``.

        Returns:
            Torques, Nm, shape ``(n,)``.
        """
        return np.array(pin.computeGeneralizedGravity(self.model, self.data, self._vector(q, "q")))

    def coriolis_matrix(self, q: ArrayLike, dq: ArrayLike) -> FloatArray:
        """Coriolis matrix ``C(q, dq)`` (Eq. 1, Eq. 29), with ``dM/dt - 2 C`` skew-symmetric.

        For the two-link arm it equals Eq. 29's matrix with the second row ``[+p1 dq1, 0]``.

        Args:
            q: Joint positions, rad, shape ``(n,)``.
            dq: Joint velocities, rad/s, shape ``(n,)``.

        Returns:
            ``C(q, dq)``, in kg m^2/s, shape ``(n, n)``.
        """
        q, dq = self._vector(q, "q"), self._vector(dq, "dq")
        return np.array(pin.computeCoriolisMatrix(self.model, self.data, q, dq))

    def forward_dynamics(
        self, q: ArrayLike, dq: ArrayLike, tau: ArrayLike, f_ee: ArrayLike | None = None
    ) -> FloatArray:
        """Joint accelerations from ``M ddq + C dq + G + J^T f_ee = tau`` (Eq. 1).

        Checks the arguments, then runs :meth:`forward_dynamics_unchecked`.

        Args:
            q: Joint positions, rad, shape ``(n,)``.
            dq: Joint velocities, rad/s, shape ``(n,)``.
            tau: Joint torques, Nm, shape ``(n,)``.
            f_ee: Force the end effector exerts on the environment, world frame, N, shape
                ``(3,)``; ``None`` means zero.

        Returns:
            ``ddq``, rad/s^2, shape ``(n,)``.

        Raises:
            RobotModelError: If an argument has the wrong shape.
        """
        q, dq = self._vector(q, "q"), self._vector(dq, "dq")
        tau = self._vector(tau, "tau")
        f = None if f_ee is None else self._vector(f_ee, "f_ee", 3)
        return self.forward_dynamics_unchecked(q, dq, tau, f)

    def forward_dynamics_unchecked(
        self, q: FloatArray, dq: FloatArray, tau: FloatArray, f_ee: FloatArray | None = None
    ) -> FloatArray:
        """:meth:`forward_dynamics` (Eq. 1, Pinocchio's ABA) without argument checks.

        The plant's 1 kHz path: the arguments must already be float64 arrays of shape ``(n,)``
        (``f_ee``: ``(3,)`` or ``None``), checked once where they enter (scenario, plant reset).

        Returns:
            ``ddq``, rad/s^2, shape ``(n,)`` (a new array).
        """
        model, data = self.model, self.data
        if f_ee is not None:
            jac = pin.computeFrameJacobian(model, data, q, self.ee_frame_id, _LWA)[:3]
            tau = tau - jac.T @ f_ee  # Eq. 1: M ddq + C dq + G = tau - J^T f_ee
        return pin.aba(model, data, q, dq, tau)

    def inverse_dynamics(
        self, q: ArrayLike, dq: ArrayLike, ddq: ArrayLike, f_ee: ArrayLike | None = None
    ) -> FloatArray:
        """Joint torques ``tau = M ddq + C dq + G + J^T f_ee`` (Eq. 1).

        Checks the arguments, then runs :meth:`inverse_dynamics_unchecked`.

        Args:
            q: Joint positions, rad, shape ``(n,)``.
            dq: Joint velocities, rad/s, shape ``(n,)``.
            ddq: Joint accelerations, rad/s^2, shape ``(n,)``.
            f_ee: Force the end effector exerts on the environment, world frame, N, shape
                ``(3,)``; ``None`` means zero.

        Returns:
            ``tau``, Nm, shape ``(n,)``.

        Raises:
            RobotModelError: If an argument has the wrong shape.
        """
        q, dq = self._vector(q, "q"), self._vector(dq, "dq")
        ddq = self._vector(ddq, "ddq")
        f = None if f_ee is None else self._vector(f_ee, "f_ee", 3)
        return self.inverse_dynamics_unchecked(q, dq, ddq, f)

    def inverse_dynamics_unchecked(
        self, q: FloatArray, dq: FloatArray, ddq: FloatArray, f_ee: FloatArray | None = None
    ) -> FloatArray:
        """:meth:`inverse_dynamics` (Eq. 1, Pinocchio's RNEA) without argument checks.

        The torque generator's 1 kHz path (Eq. 24 solved for the torque): the arguments must
        already be float64 arrays of shape ``(n,)`` (``f_ee``: ``(3,)`` or ``None``).

        Returns:
            ``tau``, Nm, shape ``(n,)`` (a new array).
        """
        tau = pin.rnea(self.model, self.data, q, dq, ddq)  # M ddq + C dq + G (a new array)
        if f_ee is not None:
            tau += self.ee_force_torque_unchecked(q, f_ee)  # Eq. 1: + J^T f_ee
        return tau

    def ee_force_torque_unchecked(self, q: FloatArray, f_ee: FloatArray) -> FloatArray:
        """``J(q)^T f_ee``, the joint torque of a force at the end-effector origin (Eq. 1), Nm.

        No argument checks: ``q`` a float64 array of shape ``(n,)``, ``f_ee`` of ``(3,)``
        (world frame, N). One frame Jacobian (the 1 kHz path of the torque generator).

        Returns:
            ``J^T f_ee``, Nm, shape ``(n,)`` (a new array).
        """
        jac = pin.computeFrameJacobian(self.model, self.data, q, self.ee_frame_id, _LWA)[:3]
        return jac.T @ f_ee

    # ---------------------------------------------------------------- frame kinematics

    def frame_placement(self, q: ArrayLike, frame: Frame) -> tuple[FloatArray, FloatArray]:
        """Pose of a frame in the world.

        Args:
            q: Joint positions, rad, shape ``(n,)``.
            frame: Frame name or id.

        Returns:
            ``(rotation_frame_to_world (3, 3), position_world (3,) in m)``.
        """
        fid = self.frame_id(frame)
        pin.forwardKinematics(self.model, self.data, self._vector(q, "q"))
        placement = pin.updateFramePlacement(self.model, self.data, fid)
        return np.array(placement.rotation), np.array(placement.translation)

    def frame_jacobian(self, q: ArrayLike, frame: Frame) -> FloatArray:
        """Frame Jacobian ``[J_v; J_w]``, ``LOCAL_WORLD_ALIGNED``, shape ``(6, n)``.

        Args:
            q: Joint positions, rad, shape ``(n,)``.
            frame: Frame name or id.

        Returns:
            Maps ``dq`` to the frame origin's linear velocity (m/s) and the frame's angular
            velocity (rad/s), both in world axes.
        """
        fid = self.frame_id(frame)
        q = self._vector(q, "q")
        return np.array(pin.computeFrameJacobian(self.model, self.data, q, fid, _LWA))

    def frame_drift(self, q: ArrayLike, dq: ArrayLike, frame: Frame) -> FloatArray:
        """Classical acceleration ``[a; alpha]`` of a frame at ``ddq = 0`` (``Jdot dq``).

        Args:
            q: Joint positions, rad, shape ``(n,)``.
            dq: Joint velocities, rad/s, shape ``(n,)``.
            frame: Frame name or id.

        Returns:
            Linear (m/s^2) and angular (rad/s^2) acceleration in world axes, shape ``(6,)``.
        """
        fid = self.frame_id(frame)
        q, dq = self._vector(q, "q"), self._vector(dq, "dq")
        pin.forwardKinematics(self.model, self.data, q, dq, self._zeros)
        acc = pin.getFrameClassicalAcceleration(self.model, self.data, fid, _LWA)
        return np.concatenate([acc.linear, acc.angular])

    def ee_position(self, q: ArrayLike) -> FloatArray:
        """Position of the end-effector frame origin in the world, m, shape ``(3,)``.

        For the two-link arm: ``(l1 cos q1 + l2 cos(q1+q2), l1 sin q1 + l2 sin(q1+q2), 0)``
        (Eq. 29).
        """
        return self.ee_position_unchecked(self._vector(q, "q"))

    def ee_position_unchecked(self, q: FloatArray) -> FloatArray:
        """:meth:`ee_position` without the argument check (the controller's 1 kHz path).

        ``q`` must already be a float64 array of shape ``(n,)``. Returns a new array, m.
        """
        # frame_placement without the frame lookup and the rotation's copy.
        pin.forwardKinematics(self.model, self.data, q)
        placement = pin.updateFramePlacement(self.model, self.data, self.ee_frame_id)
        return np.array(placement.translation)

    def ee_jacobian(self, q: ArrayLike) -> FloatArray:
        """Linear world-aligned Jacobian ``J(q)`` of the end-effector origin (Eq. 29), ``(3, n)``.

        Maps ``dq`` (rad/s) to the end-effector velocity in the world (m/s).
        """
        q = self._vector(q, "q")
        jac = pin.computeFrameJacobian(self.model, self.data, q, self.ee_frame_id, _LWA)
        return np.array(jac[:3])

    def ee_jacobian_dot_times_dq(self, q: ArrayLike, dq: ArrayLike) -> FloatArray:
        """Classical end-effector acceleration at ``ddq = 0``: ``Jdot(q, dq) dq``, m/s^2, ``(3,)``.

        With it, the end-effector acceleration is ``J(q) ddq + Jdot(q, dq) dq``.
        """
        return self.frame_drift(q, dq, self.ee_frame_id)[:3]

    def ee_pose_velocity(
        self, q: ArrayLike, dq: ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Pose and linear velocity of the end-effector frame in one kinematics pass.

        Checks the arguments, then runs :meth:`ee_pose_velocity_unchecked`.

        Args:
            q: Joint positions, rad, shape ``(n,)``.
            dq: Joint velocities, rad/s, shape ``(n,)``.

        Returns:
            ``(rotation_ee_to_world (3, 3), position_world (3,) m, velocity_world (3,) m/s)``;
            the velocity is ``J(q) dq`` of the frame origin.

        Raises:
            RobotModelError: If an argument has the wrong shape.
        """
        return self.ee_pose_velocity_unchecked(self._vector(q, "q"), self._vector(dq, "dq"))

    def ee_pose_velocity_unchecked(
        self, q: FloatArray, dq: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:meth:`ee_pose_velocity` without argument checks (the plant's 1 kHz path).

        ``q``, ``dq`` must already be float64 arrays of shape ``(n,)``. Returns new arrays.
        """
        model, data, fid = self.model, self.data, self.ee_frame_id
        pin.forwardKinematics(model, data, q, dq)
        placement = pin.updateFramePlacement(model, data, fid)
        velocity = pin.getFrameVelocity(model, data, fid, _LWA).linear
        return placement.rotation.copy(), placement.translation.copy(), velocity

    # ---------------------------------------------------------------- points fixed in a frame

    def point_position(self, q: ArrayLike, frame: Frame, offset_frame: ArrayLike) -> FloatArray:
        """World position ``p + R o`` of a point fixed in a frame.

        Args:
            q: Joint positions, rad, shape ``(n,)``.
            frame: Frame name or id.
            offset_frame: The point in frame coordinates, m, shape ``(3,)``.

        Returns:
            Position in the world, m, shape ``(3,)``.
        """
        offset = self._vector(offset_frame, "offset_frame", 3)
        rotation, position = self.frame_placement(q, frame)
        return position + rotation @ offset

    def point_jacobian(self, q: ArrayLike, frame: Frame, offset_frame: ArrayLike) -> FloatArray:
        """Linear world-aligned Jacobian ``J_v - [R o]_x J_w`` of a point fixed in a frame.

        Args:
            q: Joint positions, rad, shape ``(n,)``.
            frame: Frame name or id.
            offset_frame: The point in frame coordinates, m, shape ``(3,)``.

        Returns:
            Maps ``dq`` to the point's world velocity, shape ``(3, n)``.
        """
        fid = self.frame_id(frame)
        q = self._vector(q, "q")
        offset = self._vector(offset_frame, "offset_frame", 3)
        jac = pin.computeFrameJacobian(self.model, self.data, q, fid, _LWA)
        # computeFrameJacobian ran forward kinematics; the frame placement is current.
        r_world = pin.updateFramePlacement(self.model, self.data, fid).rotation @ offset
        return np.array(jac[:3] - pin.skew(r_world) @ jac[3:])

    def point_drift(
        self, q: ArrayLike, dq: ArrayLike, frame: Frame, offset_frame: ArrayLike
    ) -> FloatArray:
        """Classical acceleration of a point fixed in a frame at ``ddq = 0``.

        ``a + alpha x r + w x (w x r)`` with ``r = R o`` and the frame's classical acceleration
        ``[a; alpha]`` and angular velocity ``w`` (world axes).

        Args:
            q: Joint positions, rad, shape ``(n,)``.
            dq: Joint velocities, rad/s, shape ``(n,)``.
            frame: Frame name or id.
            offset_frame: The point in frame coordinates, m, shape ``(3,)``.

        Returns:
            ``d^2 p / dt^2`` for ``ddq = 0``, m/s^2, shape ``(3,)``.
        """
        fid = self.frame_id(frame)
        q, dq = self._vector(q, "q"), self._vector(dq, "dq")
        offset = self._vector(offset_frame, "offset_frame", 3)
        pin.forwardKinematics(self.model, self.data, q, dq, self._zeros)
        r_world = pin.updateFramePlacement(self.model, self.data, fid).rotation @ offset
        omega = pin.getFrameVelocity(self.model, self.data, fid, _LWA).angular
        acc = pin.getFrameClassicalAcceleration(self.model, self.data, fid, _LWA)
        return np.array(
            acc.linear + np.cross(acc.angular, r_world) + np.cross(omega, np.cross(omega, r_world))
        )
