"""Contact environment (Eq. 10 of the paper, with K_M neglected as in Section 5).

The environment is a set of frictionless, unilateral, spring-damper planes. A plane pushes back on
the tool only while the tool penetrates it, and it never pulls:

    d     = n . (point - p)                   penetration, m (> 0 inside the wall)
    d_dot = -n . v                            penetration rate, m/s
    F_n   = max(0, K_S d + K_D d_dot)         if d > 0, else 0          (Eq. 10, K_M = 0)

``n`` is the plane's unit normal, pointing out of the surface into free space. The force the tool
exerts **on the environment** (``f_ee`` in docs/architecture.md, world frame, N) is ``-n F_n``; the
wall pushes the tool with ``+n F_n``.

Section 5 reads K_M as negligible and gives K_S = 10000 N/m, K_D = 0.57 Ns/m; a natural environment
for the paper's case is a wall at x = 1.5 m with normal (-1, 0, 0), so that the tool pushes along
+x (the 10 N force command direction).

These functions run inside the 1 kHz simulation loop: per call they use plain float arithmetic on
3-vectors and allocate at most the one result array.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from vampc._validation import non_negative_float, vector3
from vampc.errors import ContactError

__all__ = ["PLANE_ALIGNMENT_COS", "ContactPlane", "Environment", "find_contact_plane"]

#: A plane is "along d" when its normal points against the force direction d within this cosine
#: (docs/mpc.md, "Force"): ``n . d < -PLANE_ALIGNMENT_COS``.
PLANE_ALIGNMENT_COS = 0.9

FloatArray = npt.NDArray[np.float64]


def _vector3(value: npt.ArrayLike, name: str) -> FloatArray:
    """Convert a configuration value to a finite, read-only float64 array of shape (3,)."""
    return vector3(value, name, ContactError)


def xyz(v: npt.ArrayLike, name: str) -> list[float]:
    """The three components of a 3-vector as Python floats (hot path, no validation copy).

    Raises:
        ContactError: If ``v`` does not have shape (3,).
    """
    if type(v) is np.ndarray and v.shape == (3,):
        return v.tolist()
    arr = np.asarray(v, dtype=np.float64)
    if arr.shape != (3,):
        raise ContactError(f"{name} must have shape (3,), got shape {arr.shape}")
    return arr.tolist()


@dataclass(frozen=True, eq=False)
class ContactPlane:
    """A frictionless, unilateral spring-damper wall (Eq. 10 with K_M = 0).

    The plane is ``{p : n . (p - point) = 0}``; free space is the side the normal points to. The
    normal is normalised on construction. Instances compare by identity (they hold arrays).

    Attributes:
        point_world: A point on the surface, world frame, m, shape (3,), read-only.
        normal_world: Unit normal out of the surface into free space, world frame, shape (3,),
            read-only.
        stiffness_N_per_m: Contact stiffness K_S, N/m (>= 0).
        damping_Ns_per_m: Contact damping K_D, Ns/m (>= 0).

    Raises:
        ContactError: On a zero or non-finite normal, a non-finite point, or a negative or
            non-finite stiffness or damping.
    """

    point_world: FloatArray
    normal_world: FloatArray
    stiffness_N_per_m: float
    damping_Ns_per_m: float
    # Cached floats for the hot path: normal components, n . point, K, D.
    _coeffs: tuple[float, float, float, float, float, float] = field(
        init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        point = _vector3(self.point_world, "ContactPlane point_world")
        normal = np.array(_vector3(self.normal_world, "ContactPlane normal_world"))
        norm = float(np.linalg.norm(normal))
        if norm < 1e-12:
            raise ContactError(f"ContactPlane normal_world must be non-zero, got {normal.tolist()}")
        normal /= norm
        normal.flags.writeable = False
        stiffness = non_negative_float(
            self.stiffness_N_per_m, "ContactPlane stiffness_N_per_m", ContactError
        )
        damping = non_negative_float(
            self.damping_Ns_per_m, "ContactPlane damping_Ns_per_m", ContactError
        )
        object.__setattr__(self, "point_world", point)
        object.__setattr__(self, "normal_world", normal)
        object.__setattr__(self, "stiffness_N_per_m", stiffness)
        object.__setattr__(self, "damping_Ns_per_m", damping)
        nx, ny, nz = normal.tolist()
        px, py, pz = point.tolist()
        offset = nx * px + ny * py + nz * pz
        object.__setattr__(self, "_coeffs", (nx, ny, nz, offset, stiffness, damping))

    def penetration_m(self, p_world: npt.ArrayLike) -> float:
        """Penetration depth ``d = n . (point - p)`` of a tool point.

        Args:
            p_world: Tool position, world frame, m, shape (3,).

        Returns:
            The penetration in m: positive inside the wall, negative in free space.

        Raises:
            ContactError: If ``p_world`` does not have shape (3,).
        """
        nx, ny, nz, offset, _, _ = self._coeffs
        x, y, z = xyz(p_world, "p_world")
        return offset - (nx * x + ny * y + nz * z)

    def penetration_rate_m_s(self, v_world: npt.ArrayLike) -> float:
        """Penetration rate ``d_dot = -n . v`` of a tool point.

        Args:
            v_world: Tool velocity, world frame, m/s, shape (3,).

        Returns:
            The rate of change of the penetration in m/s (positive when moving into the wall).

        Raises:
            ContactError: If ``v_world`` does not have shape (3,).
        """
        nx, ny, nz, _, _, _ = self._coeffs
        vx, vy, vz = xyz(v_world, "v_world")
        return -(nx * vx + ny * vy + nz * vz)

    def normal_force_N(self, p_world: npt.ArrayLike, v_world: npt.ArrayLike) -> float:
        """Magnitude of the unilateral contact force, Eq. 10 with K_M = 0.

        ``max(0, K d + D d_dot)`` while ``d > 0``, else 0: no force out of contact, and the damping
        term never makes the wall pull the tool back when it leaves quickly.

        Args:
            p_world: Tool position, world frame, m, shape (3,).
            v_world: Tool velocity, world frame, m/s, shape (3,).

        Returns:
            The normal force magnitude in N (>= 0).

        Raises:
            ContactError: If an argument does not have shape (3,).
        """
        nx, ny, nz, offset, stiffness, damping = self._coeffs
        x, y, z = xyz(p_world, "p_world")
        d = offset - (nx * x + ny * y + nz * z)
        if d <= 0.0:
            return 0.0
        vx, vy, vz = xyz(v_world, "v_world")
        f = stiffness * d - damping * (nx * vx + ny * vy + nz * vz)
        return f if f > 0.0 else 0.0

    def force_on_environment(self, p_world: npt.ArrayLike, v_world: npt.ArrayLike) -> FloatArray:
        """Force the tool exerts on this wall, ``-n * normal_force_N(p, v)``.

        Args:
            p_world: Tool position, world frame, m, shape (3,).
            v_world: Tool velocity, world frame, m/s, shape (3,).

        Returns:
            The force on the environment (``f_ee``), world frame, N, shape (3,). The wall pushes
            the tool with the opposite force.

        Raises:
            ContactError: If an argument does not have shape (3,).
        """
        f = self.normal_force_N(p_world, v_world)
        nx, ny, nz = self._coeffs[:3]
        return np.array((-nx * f, -ny * f, -nz * f))


@dataclass(frozen=True, eq=False)
class Environment:
    """A set of contact planes; the contact forces of all planes add up.

    Attributes:
        planes: The contact planes (any iterable is stored as a tuple). May be empty.

    Raises:
        ContactError: If an element of ``planes`` is not a :class:`ContactPlane`.
    """

    planes: tuple[ContactPlane, ...] = ()
    _coeffs: tuple[tuple[float, float, float, float, float, float], ...] = field(
        init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        planes = self.planes
        if isinstance(planes, ContactPlane):
            planes = (planes,)
        elif not isinstance(planes, Iterable):
            raise ContactError(
                f"Environment planes must be a sequence of ContactPlane, got {planes!r}"
            )
        planes = tuple(planes)
        for i, plane in enumerate(planes):
            if not isinstance(plane, ContactPlane):
                raise ContactError(
                    f"Environment planes[{i}] must be a ContactPlane, got {type(plane).__name__}"
                )
        object.__setattr__(self, "planes", planes)
        object.__setattr__(self, "_coeffs", tuple(plane._coeffs for plane in planes))

    @property
    def is_empty(self) -> bool:
        """True if the environment has no planes (free space everywhere)."""
        return not self.planes

    def force_on_environment(self, p_world: npt.ArrayLike, v_world: npt.ArrayLike) -> FloatArray:
        """Total force the tool exerts on the environment (``f_ee``), summed over the planes.

        Args:
            p_world: Tool position, world frame, m, shape (3,).
            v_world: Tool velocity, world frame, m/s, shape (3,).

        Returns:
            The force on the environment, world frame, N, shape (3,) (zeros out of contact).

        Raises:
            ContactError: If an argument does not have shape (3,).
        """
        x, y, z = xyz(p_world, "p_world")
        vx, vy, vz = xyz(v_world, "v_world")
        fx = fy = fz = 0.0
        for nx, ny, nz, offset, stiffness, damping in self._coeffs:
            d = offset - (nx * x + ny * y + nz * z)
            if d <= 0.0:
                continue
            f = stiffness * d - damping * (nx * vx + ny * vy + nz * vz)
            if f > 0.0:
                fx -= nx * f
                fy -= ny * f
                fz -= nz * f
        return np.array((fx, fy, fz))

    def normal_forces_N(self, p_world: npt.ArrayLike, v_world: npt.ArrayLike) -> FloatArray:
        """Normal force magnitude of each plane (see :meth:`ContactPlane.normal_force_N`).

        Args:
            p_world: Tool position, world frame, m, shape (3,).
            v_world: Tool velocity, world frame, m/s, shape (3,).

        Returns:
            The force magnitudes in N (>= 0), shape (n_planes,), in the order of ``planes``.

        Raises:
            ContactError: If an argument does not have shape (3,).
        """
        x, y, z = xyz(p_world, "p_world")
        vx, vy, vz = xyz(v_world, "v_world")
        out = []
        for nx, ny, nz, offset, stiffness, damping in self._coeffs:
            d = offset - (nx * x + ny * y + nz * z)
            f = stiffness * d - damping * (nx * vx + ny * vy + nz * vz) if d > 0.0 else 0.0
            out.append(f if f > 0.0 else 0.0)
        return np.array(out, dtype=np.float64)

    def penetrations_m(self, p_world: npt.ArrayLike) -> FloatArray:
        """Penetration depth of each plane (see :meth:`ContactPlane.penetration_m`).

        Args:
            p_world: Tool position, world frame, m, shape (3,).

        Returns:
            The penetrations in m (positive inside a wall), shape (n_planes,).

        Raises:
            ContactError: If ``p_world`` does not have shape (3,).
        """
        x, y, z = xyz(p_world, "p_world")
        return np.array(
            [offset - (nx * x + ny * y + nz * z) for nx, ny, nz, offset, _, _ in self._coeffs],
            dtype=np.float64,
        )


def find_contact_plane(
    environment: Environment, direction_world: npt.ArrayLike
) -> ContactPlane | None:
    """The environment plane the force command pushes on (docs/mpc.md, "Force").

    Args:
        environment: The (controller's) environment model.
        direction_world: Unit force direction d, world frame, shape (3,).

    Returns:
        The plane whose normal is most anti-parallel to ``d`` (cosine below
        ``-PLANE_ALIGNMENT_COS``), or None.

    Raises:
        ContactError: If ``direction_world`` does not have shape (3,).
    """
    dx, dy, dz = xyz(direction_world, "direction_world")
    best, best_cos = None, -PLANE_ALIGNMENT_COS
    for plane, (nx, ny, nz, _, _, _) in zip(environment.planes, environment._coeffs, strict=True):
        c = nx * dx + ny * dy + nz * dz
        if c < best_cos:
            best, best_cos = plane, c
    return best
