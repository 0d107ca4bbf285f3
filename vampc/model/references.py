"""Desired end-effector path and force command profile (Eq. 31 and Section 5.1 of the paper).

The desired path is a sequence of contiguous phases, each holding a position, moving linearly, or
moving along a minimum-jerk (quintic) profile. The paper's Section 5 case is

    approach     hold at P1 = (1.5, 0.4, 0) m               0 <= t < 1.5 s
    interaction  linear P1 -> (1.5, 0.435, 0) m             1.5 <= t <= 5 s

which is Eq. 31, ``p_d = (1.5, 0.4 + 0.01 (t - 1.5), 0)``. (The text's P2 = (1.5, 0.365, 0) m
contradicts Eq. 31; which one to follow is a scenario choice, not this module's.)

The force command is piecewise constant along a fixed unit direction (Section 5: 10 N along +x
from 2 s to 4 s), optionally with linear ramps at the start and end of each segment.

The evaluation methods are called at 1 kHz: they cache the index of the current phase or segment
and use plain float arithmetic, allocating only the result array.
"""

from __future__ import annotations

from bisect import bisect_right
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from typing import Literal

import numpy as np
import numpy.typing as npt

from vampc._validation import finite_float, vector3
from vampc.errors import ConfigError

__all__ = ["DesiredPath", "ForceCommand", "PathPhase", "PhaseKind"]

FloatArray = npt.NDArray[np.float64]
PhaseKind = Literal["hold", "linear", "min_jerk"]

_PHASE_KINDS = ("hold", "linear", "min_jerk")
# Tolerance for phase contiguity (phase i ends where phase i+1 starts), s.
_CONTIGUITY_TOL_S = 1e-9
# Tolerance for the orthonormality of the fixed path rotation.
_ROTATION_TOL = 1e-6


def _finite_float(value: object, name: str) -> float:
    return finite_float(value, name, lambda msg: ConfigError(msg, value=value))


def _vector3(value: npt.ArrayLike, name: str) -> FloatArray:
    return vector3(value, name, lambda msg: ConfigError(msg, value=value))


# --------------------------------------------------------------------------------------------------
# Desired path
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PathPhase:
    """One phase of a desired path, active on ``[start_s, end_s]``.

    Kinds, with ``tau = (t - start_s) / (end_s - start_s)`` in [0, 1]:

    - ``"hold"``: stays at ``from_position_world`` (``to_position_world`` is optional and
      ignored; it defaults to ``from_position_world``).
    - ``"linear"``: ``from + tau (to - from)``, constant velocity.
    - ``"min_jerk"``: ``from + (10 tau^3 - 15 tau^4 + 6 tau^5)(to - from)``, zero velocity and
      acceleration at both ends.

    Instances compare by identity (they hold arrays).

    Attributes:
        name: Phase name (reported as ``Observation.phase``).
        kind: ``"hold"``, ``"linear"`` or ``"min_jerk"``.
        start_s: Start time, s.
        end_s: End time, s (> ``start_s``).
        from_position_world: Position at ``start_s``, world frame, m, shape (3,), read-only.
        to_position_world: Position at ``end_s``, world frame, m, shape (3,), read-only; required
            for ``"linear"`` and ``"min_jerk"``.

    Raises:
        ConfigError: On an unknown kind, an empty name, non-finite or reversed times, positions
            that are not finite 3-vectors, or a missing target of a moving phase. The message
            names the phase.
    """

    name: str
    kind: PhaseKind
    start_s: float
    end_s: float
    from_position_world: FloatArray
    to_position_world: FloatArray | None = None
    # Cached floats: (kind code, start, end, 1/duration, from xyz, delta xyz, end position xyz).
    _cache: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        name = self.name
        if not isinstance(name, str) or not name:
            raise ConfigError(f"path phase name must be a non-empty string, got {name!r}")
        label = f"path phase '{name}'"
        if self.kind not in _PHASE_KINDS:
            raise ConfigError(
                f"{label}: kind must be one of {', '.join(_PHASE_KINDS)}, got {self.kind!r}",
                value=self.kind,
            )
        start = _finite_float(self.start_s, f"{label}: start_s")
        end = _finite_float(self.end_s, f"{label}: end_s")
        if not end > start:
            raise ConfigError(
                f"{label}: end_s ({end}) must be greater than start_s ({start})", value=end
            )
        p0 = _vector3(self.from_position_world, f"{label}: from_position_world")
        if self.to_position_world is None:
            if self.kind != "hold":
                raise ConfigError(f"{label}: to_position_world is required for kind {self.kind!r}")
            p1 = p0
        else:
            p1 = _vector3(self.to_position_world, f"{label}: to_position_world")
        object.__setattr__(self, "start_s", start)
        object.__setattr__(self, "end_s", end)
        object.__setattr__(self, "from_position_world", p0)
        object.__setattr__(self, "to_position_world", p1)
        code = _PHASE_KINDS.index(self.kind)
        x0, y0, z0 = p0.tolist()
        if code == 0:  # hold: the target is ignored
            delta = (0.0, 0.0, 0.0)
            final = (x0, y0, z0)
        else:
            x1, y1, z1 = p1.tolist()
            delta = (x1 - x0, y1 - y0, z1 - z0)
            final = (x1, y1, z1)
        cache = (code, start, end, 1.0 / (end - start), (x0, y0, z0), delta, final)
        object.__setattr__(self, "_cache", cache)

    @property
    def duration_s(self) -> float:
        """Phase duration, s."""
        return self.end_s - self.start_s

    def position(self, t_s: float) -> FloatArray:
        """Desired position at ``t_s`` (clamped to the phase's time interval).

        Args:
            t_s: Time, s.

        Returns:
            Position, world frame, m, shape (3,).
        """
        return np.array(_phase_position(self._cache, t_s))

    def velocity(self, t_s: float) -> FloatArray:
        """Desired velocity at ``t_s`` (zero outside the phase's time interval).

        Args:
            t_s: Time, s.

        Returns:
            Velocity, world frame, m/s, shape (3,).
        """
        return np.array(_phase_velocity(self._cache, t_s))


def _phase_position(cache: tuple, t_s: float) -> tuple[float, float, float]:
    code, start, end, inv_duration, p0, delta, final = cache
    if code == 0 or t_s <= start:
        return p0
    if t_s >= end:
        return final
    tau = (t_s - start) * inv_duration
    if code == 2:  # min_jerk: 10 tau^3 - 15 tau^4 + 6 tau^5
        tau = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
    return (p0[0] + tau * delta[0], p0[1] + tau * delta[1], p0[2] + tau * delta[2])


def _phase_velocity(cache: tuple, t_s: float) -> tuple[float, float, float]:
    code, start, end, inv_duration, _, delta, _ = cache
    if code == 0 or t_s < start or t_s > end:
        return (0.0, 0.0, 0.0)
    if code == 1:
        rate = inv_duration
    else:  # min_jerk: d/dt = 30 tau^2 (1 - tau)^2 / T
        tau = (t_s - start) * inv_duration
        one_minus = 1.0 - tau
        rate = 30.0 * tau * tau * one_minus * one_minus * inv_duration
    return (rate * delta[0], rate * delta[1], rate * delta[2])


class DesiredPath:
    """A desired end-effector path made of contiguous phases, with a fixed orientation.

    Phase ``i`` is active on ``[start_i, end_i)``; the last phase also at its end time. Before the
    first phase the path holds the first phase's start position; after the last phase it holds
    the last phase's end position (velocity zero in both cases).

    Args:
        phases: The phases, sorted by time, contiguous (phase i ends where phase i+1 starts, within
            1e-9 s), with unique names; at least one.
        rotation_frame_to_world: Fixed orientation of the end-effector frame, a rotation matrix
            (3, 3); identity by default.

    Raises:
        ConfigError: On no phases, an element that is not a :class:`PathPhase`, unsorted,
            overlapping or gapped phases, duplicate names (each message names the phase), or a
            rotation that is not a proper rotation matrix.
    """

    __slots__ = ("_caches", "_index", "_names", "_phases", "_pose_template", "_rotation", "_starts")

    def __init__(
        self,
        phases: Iterable[PathPhase],
        rotation_frame_to_world: npt.ArrayLike | None = None,
    ) -> None:
        if isinstance(phases, PathPhase):
            phases = (phases,)
        phases = tuple(phases)
        if not phases:
            raise ConfigError("DesiredPath needs at least one phase")
        for i, phase in enumerate(phases):
            if not isinstance(phase, PathPhase):
                raise ConfigError(
                    f"DesiredPath phases[{i}] must be a PathPhase, got {type(phase).__name__}",
                )
        names: dict[str, int] = {}
        for i, phase in enumerate(phases):
            if phase.name in names:
                raise ConfigError(
                    f"path phase '{phase.name}' (index {i}) has the same name as phase "
                    f"{names[phase.name]}; phase names must be unique",
                    value=phase.name,
                )
            names[phase.name] = i
        for prev, phase in pairwise(phases):
            gap = phase.start_s - prev.end_s
            if abs(gap) > _CONTIGUITY_TOL_S:
                what = "overlaps" if gap < 0 else "leaves a gap after"
                raise ConfigError(
                    f"path phase '{phase.name}' (start_s = {phase.start_s}) {what} the previous "
                    f"phase '{prev.name}' (end_s = {prev.end_s}); phases must be sorted and "
                    "contiguous",
                    value=phase.name,
                )

        if rotation_frame_to_world is None:
            rotation = np.eye(3)
        else:
            try:
                rotation = np.array(rotation_frame_to_world, dtype=np.float64)
            except (TypeError, ValueError) as e:
                raise ConfigError(
                    f"DesiredPath rotation_frame_to_world must be a 3x3 matrix of numbers, got "
                    f"{rotation_frame_to_world!r}",
                ) from e
            if rotation.shape != (3, 3):
                raise ConfigError(
                    f"DesiredPath rotation_frame_to_world must have shape (3, 3), got shape "
                    f"{rotation.shape}",
                )
            if (
                not np.all(np.isfinite(rotation))
                or not np.allclose(rotation.T @ rotation, np.eye(3), atol=_ROTATION_TOL)
                or abs(float(np.linalg.det(rotation)) - 1.0) > _ROTATION_TOL
            ):
                raise ConfigError(
                    "DesiredPath rotation_frame_to_world must be a rotation matrix (orthonormal, "
                    f"det = +1), got {rotation.tolist()}",
                )
        rotation.flags.writeable = False
        template = np.eye(4)
        template[:3, :3] = rotation

        self._phases = phases
        self._names = names
        self._caches = tuple(phase._cache for phase in phases)
        self._starts = [phase.start_s for phase in phases]
        self._rotation = rotation
        self._pose_template = template
        self._index = 0

    def __repr__(self) -> str:
        inner = ", ".join(f"{p.name}:{p.kind}[{p.start_s:g}, {p.end_s:g}]" for p in self._phases)
        return f"DesiredPath({inner})"

    @property
    def phases(self) -> tuple[PathPhase, ...]:
        """The phases, in time order."""
        return self._phases

    @property
    def rotation_frame_to_world(self) -> FloatArray:
        """Fixed end-effector orientation, (3, 3), read-only."""
        return self._rotation

    @property
    def start_s(self) -> float:
        """Start time of the first phase, s."""
        return self._phases[0].start_s

    @property
    def end_s(self) -> float:
        """End time of the last phase, s."""
        return self._phases[-1].end_s

    @property
    def duration_s(self) -> float:
        """Time from the start of the first phase to the end of the last, s."""
        return self._phases[-1].end_s - self._phases[0].start_s

    def _phase_index(self, t_s: float) -> int:
        """Index of the phase active at ``t_s`` (clamped), using the cached index when possible."""
        i = self._index
        starts = self._starts
        n = len(starts)
        # Fast path: same phase as last call, or the next one.
        if t_s >= starts[i]:
            if i + 1 == n or t_s < starts[i + 1]:
                return i
            if i + 2 == n or t_s < starts[i + 2]:
                self._index = i + 1
                return i + 1
        i = bisect_right(starts, t_s) - 1
        if i < 0:
            i = 0
        self._index = i
        return i

    def position(self, t_s: float) -> FloatArray:
        """Desired position at ``t_s``.

        Args:
            t_s: Time, s.

        Returns:
            Position, world frame, m, shape (3,).
        """
        return np.array(_phase_position(self._caches[self._phase_index(t_s)], t_s))

    def positions(self, times_s: Sequence[float]) -> FloatArray:
        """Desired positions at several times: row ``i`` is :meth:`position` at ``times_s[i]``.

        The same float arithmetic per time (bit for bit); one array for all times.

        Args:
            times_s: Times, s (best in increasing order: the phase index is cached).

        Returns:
            Positions, world frame, m, shape (len(times_s), 3).
        """
        caches, index = self._caches, self._phase_index
        rows = [_phase_position(caches[index(t)], t) for t in times_s]
        return np.array(rows, dtype=float).reshape(len(rows), 3)

    def velocity(self, t_s: float) -> FloatArray:
        """Desired velocity at ``t_s`` (analytic derivative of :meth:`position`).

        At a phase boundary the velocity of the phase that starts there is returned; at the end
        time of the last phase, that phase's own velocity; after it, zero.

        Args:
            t_s: Time, s.

        Returns:
            Velocity, world frame, m/s, shape (3,).
        """
        return np.array(_phase_velocity(self._caches[self._phase_index(t_s)], t_s))

    def phase_name(self, t_s: float) -> str:
        """Name of the phase active at ``t_s`` (first phase before the start, last after the end).

        Args:
            t_s: Time, s.

        Returns:
            The phase name.
        """
        return self._phases[self._phase_index(t_s)].name

    def pose(self, t_s: float) -> FloatArray:
        """Desired homogeneous pose at ``t_s``: the fixed rotation and :meth:`position`.

        Args:
            t_s: Time, s.

        Returns:
            Transform from the end-effector frame to the world frame, (4, 4).
        """
        pose = self._pose_template.copy()
        pose[:3, 3] = _phase_position(self._caches[self._phase_index(t_s)], t_s)
        return pose

    def phase_bounds(self, name: str) -> tuple[float, float]:
        """Start and end time of a phase.

        Args:
            name: Phase name.

        Returns:
            ``(start_s, end_s)``, s.

        Raises:
            ConfigError: If there is no phase of that name (the message lists the names).
        """
        i = self._names.get(name)
        if i is None:
            raise ConfigError(
                f"no path phase named {name!r}; phases: {', '.join(self._names)}", value=name
            )
        phase = self._phases[i]
        return phase.start_s, phase.end_s


# --------------------------------------------------------------------------------------------------
# Force command
# --------------------------------------------------------------------------------------------------


class ForceCommand:
    """Piecewise-constant normal-force command along a fixed unit direction.

    Segment ``(start_s, end_s, force_N)`` commands ``force_N`` on ``[start_s, end_s)``; outside
    all segments the command is 0. With ``ramp_s > 0`` the magnitude rises linearly from 0 to
    ``force_N`` over ``[start_s, start_s + ramp_s]`` and falls back to 0 over
    ``[end_s - ramp_s, end_s]`` (the ramps lie inside the segment, so the command is continuous).

    Args:
        direction_world: Direction of the commanded force on the environment, world frame,
            shape (3,); normalised on construction.
        segments: ``(start_s, end_s, force_N)`` triples, non-overlapping (touching is allowed),
            ``end_s > start_s``, ``force_N >= 0``; stored sorted by start time.
        ramp_s: Ramp duration at each segment start and end, s (>= 0, at most half of every
            segment's duration).

    Raises:
        ConfigError: On a zero or non-finite direction, a malformed, reversed or overlapping
            segment, a negative force, or a negative or too long ramp.
    """

    __slots__ = ("_direction", "_direction_xyz", "_ends", "_forces", "_index", "_ramp", "_starts")

    def __init__(
        self,
        direction_world: npt.ArrayLike = (1.0, 0.0, 0.0),
        segments: Iterable[tuple[float, float, float]] = (),
        ramp_s: float = 0.0,
    ) -> None:
        direction = np.array(_vector3(direction_world, "ForceCommand direction_world"))
        norm = float(np.linalg.norm(direction))
        if norm < 1e-12:
            raise ConfigError(
                f"ForceCommand direction_world must be non-zero, got {direction.tolist()}",
            )
        direction /= norm
        direction.flags.writeable = False

        ramp = _finite_float(ramp_s, "ForceCommand ramp_s")
        if ramp < 0.0:
            raise ConfigError(f"ForceCommand ramp_s must be >= 0, got {ramp_s!r}", value=ramp_s)

        parsed: list[tuple[float, float, float]] = []
        for i, segment in enumerate(segments):
            label = f"segments[{i}]"
            try:
                start_raw, end_raw, force_raw = segment
            except (TypeError, ValueError) as e:
                raise ConfigError(
                    f"ForceCommand {label} must be (start_s, end_s, force_N), got {segment!r}",
                    value=segment,
                ) from e
            start = _finite_float(start_raw, f"ForceCommand {label} start_s")
            end = _finite_float(end_raw, f"ForceCommand {label} end_s")
            force = _finite_float(force_raw, f"ForceCommand {label} force_N")
            if not end > start:
                raise ConfigError(
                    f"ForceCommand {label}: end_s ({end}) must be greater than start_s ({start})",
                    value=segment,
                )
            if force < 0.0:
                raise ConfigError(
                    f"ForceCommand {label}: force_N must be >= 0, got {force}",
                    value=segment,
                )
            if 2.0 * ramp > end - start + 1e-12:
                raise ConfigError(
                    f"ForceCommand {label}: two ramps of ramp_s = {ramp} s do not fit in the "
                    f"segment [{start}, {end}] s",
                    value=segment,
                )
            parsed.append((start, end, force))
        parsed.sort()
        for a, b in pairwise(parsed):
            if b[0] < a[1]:
                raise ConfigError(
                    f"ForceCommand segments overlap: [{a[0]}, {a[1]}] s and [{b[0]}, {b[1]}] s",
                )

        self._direction = direction
        self._direction_xyz = tuple(direction.tolist())
        self._ramp = ramp
        self._starts = [s[0] for s in parsed]
        self._ends = [s[1] for s in parsed]
        self._forces = [s[2] for s in parsed]
        self._index = 0

    def __repr__(self) -> str:
        segments = tuple(zip(self._starts, self._ends, self._forces, strict=True))
        return (
            f"ForceCommand(direction_world={list(self._direction_xyz)}, segments={segments}, "
            f"ramp_s={self._ramp})"
        )

    @property
    def direction_world(self) -> FloatArray:
        """Unit direction of the commanded force, world frame, shape (3,), read-only."""
        return self._direction

    @property
    def segments(self) -> tuple[tuple[float, float, float], ...]:
        """The ``(start_s, end_s, force_N)`` segments, sorted by start time."""
        return tuple(zip(self._starts, self._ends, self._forces, strict=True))

    @property
    def ramp_s(self) -> float:
        """Ramp duration at each segment start and end, s."""
        return self._ramp

    @property
    def first_active_time_s(self) -> float | None:
        """Start of the first segment, s, or None if there is no segment."""
        return self._starts[0] if self._starts else None

    def _segment_index(self, t_s: float) -> int:
        """Index of the segment containing ``t_s``, or -1 if none (uses a cached index)."""
        starts = self._starts
        if not starts:
            return -1
        i = self._index
        if not (starts[i] <= t_s < self._ends[i]):
            i = bisect_right(starts, t_s) - 1
            if i < 0 or t_s >= self._ends[i]:
                return -1
            self._index = i
        return i

    def is_active(self, t_s: float) -> bool:
        """True if ``t_s`` lies inside a segment (``start_s <= t_s < end_s``).

        Args:
            t_s: Time, s.

        Returns:
            Whether a segment is active (the magnitude may still be 0 on a ramp's first instant or
            for a 0 N segment).
        """
        return self._segment_index(t_s) >= 0

    def magnitude_N(self, t_s: float) -> float:
        """Commanded force magnitude at ``t_s``.

        Args:
            t_s: Time, s.

        Returns:
            The magnitude in N (>= 0).
        """
        i = self._segment_index(t_s)
        if i < 0:
            return 0.0
        force = self._forces[i]
        ramp = self._ramp
        if ramp > 0.0:
            elapsed = t_s - self._starts[i]
            remaining = self._ends[i] - t_s
            shortest = elapsed if elapsed < remaining else remaining
            if shortest < ramp:
                return force * shortest / ramp
        return force

    def unloading_bound_N(self, times_s: Sequence[float], unload_time_s: float) -> FloatArray:
        """The command at ``times_s``, each decrease spread over the ``unload_time_s`` before it.

        At a segment's end ``e``, where F* falls from ``F*(e-)`` to ``F*(e)``, the profile is
        lowered to the line ``F*(e) + (F*(e-) - F*(e)) (e - t) / T`` for ``t < e`` where that
        is lower (rises are kept as they are): a plan kept under it unloads ahead of a step down
        instead of having to drop the whole force at once. The line passes ``F*(e-)`` at
        ``e - T``, so before that it can lower only a higher, earlier segment: with a short
        segment of a small force between a large one and the end, the large one is unloaded
        along the small decrease's shallower line, earlier than ``T`` before its own end. Ends
        more than ``T`` after the last of ``times_s`` are not looked at.

        Args:
            times_s: Times, s.
            unload_time_s: ``T``, s (> 0).

        Returns:
            The profile at the times, N, shape (len(times_s),) (a new array).
        """
        out = np.fromiter(map(self.magnitude_N, times_s), float, len(times_s))
        if not self._ends or len(out) == 0:
            return out
        first, last = min(times_s), max(times_s) + unload_time_s
        for end, before in zip(self._ends, self._forces, strict=True):
            if end <= first or end > last:
                continue  # past, or too far ahead to lower any of the times
            after = self.magnitude_N(end)
            if after >= before:
                continue
            rate = (before - after) / unload_time_s
            for i, t in enumerate(times_s):
                if t < end:
                    lowered = after + rate * (end - t)
                    if lowered < out[i]:
                        out[i] = lowered
        return out

    def vector_world(self, t_s: float) -> FloatArray:
        """Commanded force vector ``magnitude_N(t_s) * direction_world``.

        Args:
            t_s: Time, s.

        Returns:
            The commanded force on the environment, world frame, N, shape (3,).
        """
        f = self.magnitude_N(t_s)
        dx, dy, dz = self._direction_xyz
        return np.array((f * dx, f * dy, f * dz))
