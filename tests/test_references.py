"""Tests of vampc.model.references: the desired path (Eq. 31), the force command (Section 5.1)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vampc.errors import ConfigError
from vampc.model.references import DesiredPath, ForceCommand, PathPhase

P1 = (1.5, 0.4, 0.0)
P2_EQ31 = (1.5, 0.435, 0.0)  # end of Eq. 31 at t = 5 s (the text's P2 = 0.365 contradicts it)


def eq31(t: float) -> np.ndarray:
    """Eq. 31 of the paper, valid on the interaction phase [1.5, 5] s."""
    return np.array([1.5, 0.4 + 0.01 * (t - 1.5), 0.0])


@pytest.fixture
def paper_path() -> DesiredPath:
    return DesiredPath(
        (
            PathPhase("approach", "hold", 0.0, 1.5, P1),
            PathPhase("interaction", "linear", 1.5, 5.0, P1, P2_EQ31),
        )
    )


def finite_difference(path: DesiredPath, t: float, h: float = 1e-6) -> np.ndarray:
    return (path.position(t + h) - path.position(t - h)) / (2.0 * h)


# --------------------------------------------------------------------------------------------------
# Section 5 path
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("t", [1.5, 1.6, 2.0, 2.75, 3.3, 4.0, 4.999, 5.0])
def test_paper_path_matches_eq31(paper_path: DesiredPath, t: float) -> None:
    np.testing.assert_allclose(paper_path.position(t), eq31(t), atol=1e-12)
    np.testing.assert_allclose(paper_path.velocity(t), [0.0, 0.01, 0.0], atol=1e-12)
    assert paper_path.phase_name(t) == ("interaction" if t >= 1.5 else "approach")


@pytest.mark.parametrize("t", [0.0, 0.5, 1.0, 1.4999])
def test_paper_path_holds_p1_during_approach(paper_path: DesiredPath, t: float) -> None:
    np.testing.assert_array_equal(paper_path.position(t), P1)
    np.testing.assert_array_equal(paper_path.velocity(t), np.zeros(3))
    assert paper_path.phase_name(t) == "approach"


def test_paper_path_outside_and_bounds(paper_path: DesiredPath) -> None:
    np.testing.assert_array_equal(paper_path.position(-1.0), P1)
    assert paper_path.phase_name(-1.0) == "approach"
    np.testing.assert_allclose(paper_path.position(7.0), P2_EQ31)
    np.testing.assert_array_equal(paper_path.velocity(7.0), np.zeros(3))
    assert paper_path.phase_name(7.0) == "interaction"
    assert paper_path.phase_bounds("approach") == (0.0, 1.5)
    assert paper_path.phase_bounds("interaction") == (1.5, 5.0)
    assert paper_path.duration_s == 5.0
    assert paper_path.start_s == 0.0 and paper_path.end_s == 5.0
    assert [p.name for p in paper_path.phases] == ["approach", "interaction"]


def test_phase_lookup_any_order(paper_path: DesiredPath) -> None:
    """The cached phase index must not make out-of-order queries wrong."""
    rng = np.random.default_rng(0)
    for t in rng.uniform(-1.0, 6.0, 200):
        expected = P1 if t < 1.5 else eq31(min(t, 5.0))
        np.testing.assert_allclose(paper_path.position(t), expected, atol=1e-12)


def test_positions_are_position_per_time_bit_for_bit() -> None:
    p0, p1, p2 = np.array([0.1, 0.2, 0.3]), np.array([1.0, -1.0, 2.5]), np.array([0.7, 0.4, 0.0])
    path = DesiredPath(
        (
            PathPhase("hold", "hold", 0.0, 0.5, p0),
            PathPhase("jerk", "min_jerk", 0.5, 1.7, p0, p1),
            PathPhase("line", "linear", 1.7, 3.1, p1, p2),
        )
    )
    rng = np.random.default_rng(1)
    grid = (np.arange(-0.2, 3.5, 0.0071) + 0.02 * np.arange(1, 8)[:, None]).tolist()
    for times in [*grid, rng.uniform(-1.0, 4.0, 50).tolist(), [0.5, 1.7, 3.1], [2.0], []]:
        batched = path.positions(times)
        assert batched.shape == (len(times), 3)
        single = np.array([path.position(t) for t in times]).reshape(len(times), 3)
        assert batched.tobytes() == single.tobytes()


def test_pose_uses_fixed_rotation() -> None:
    c, s = math.cos(0.3), math.sin(0.3)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    path = DesiredPath((PathPhase("hold", "hold", 0.0, 1.0, P1),), rotation)
    pose = path.pose(0.5)
    assert pose.shape == (4, 4)
    np.testing.assert_allclose(pose[:3, :3], rotation)
    np.testing.assert_allclose(pose[:3, 3], P1)
    np.testing.assert_array_equal(pose[3], [0.0, 0.0, 0.0, 1.0])
    pose[0, 3] = 99.0  # a fresh array each call
    np.testing.assert_allclose(path.pose(0.5)[:3, 3], P1)
    np.testing.assert_allclose(path.rotation_frame_to_world, rotation)
    # Default orientation: identity.
    default = DesiredPath((PathPhase("hold", "hold", 0.0, 1.0, P1),))
    np.testing.assert_array_equal(default.pose(0.2)[:3, :3], np.eye(3))


# --------------------------------------------------------------------------------------------------
# Phase kinds
# --------------------------------------------------------------------------------------------------


def test_min_jerk_endpoints_and_velocity() -> None:
    p0, p1 = np.array([0.0, 1.0, 2.0]), np.array([1.0, -1.0, 2.5])
    path = DesiredPath((PathPhase("move", "min_jerk", 1.0, 3.0, p0, p1),))
    np.testing.assert_allclose(path.position(1.0), p0)
    np.testing.assert_allclose(path.position(3.0), p1)
    np.testing.assert_allclose(path.position(2.0), 0.5 * (p0 + p1))  # symmetric profile
    np.testing.assert_allclose(path.velocity(1.0), np.zeros(3), atol=1e-15)
    np.testing.assert_allclose(path.velocity(3.0), np.zeros(3), atol=1e-15)
    # Peak velocity at mid-time is 15/8 of the mean velocity.
    np.testing.assert_allclose(path.velocity(2.0), 15.0 / 8.0 * (p1 - p0) / 2.0)
    # Quintic 10 tau^3 - 15 tau^4 + 6 tau^5 at tau = 0.25.
    tau = 0.25
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    np.testing.assert_allclose(path.position(1.5), p0 + s * (p1 - p0))


@pytest.mark.parametrize("kind", ["linear", "min_jerk"])
def test_velocity_matches_finite_differences(kind: str) -> None:
    path = DesiredPath(
        (
            PathPhase("wait", "hold", 0.0, 0.5, (0.1, 0.2, 0.3)),
            PathPhase("go", kind, 0.5, 2.0, (0.1, 0.2, 0.3), (0.6, -0.4, 0.9)),  # type: ignore[arg-type]
            PathPhase("back", kind, 2.0, 2.7, (0.6, -0.4, 0.9), (0.0, 0.0, 0.0)),  # type: ignore[arg-type]
        )
    )
    for t in np.linspace(0.01, 2.69, 57):
        if min(abs(t - 0.5), abs(t - 2.0)) < 1e-3:
            continue  # kinks of the linear profile
        np.testing.assert_allclose(path.velocity(t), finite_difference(path, t), atol=1e-6)


def test_hold_ignores_target() -> None:
    phase = PathPhase("hold", "hold", 0.0, 1.0, P1, (9.0, 9.0, 9.0))
    np.testing.assert_array_equal(phase.position(0.5), P1)
    np.testing.assert_array_equal(phase.velocity(0.5), np.zeros(3))
    default = PathPhase("hold", "hold", 0.0, 1.0, P1)
    np.testing.assert_array_equal(default.to_position_world, P1)
    assert default.duration_s == 1.0


def test_single_phase_accepted_and_arrays_read_only() -> None:
    phase = PathPhase("only", "linear", 0.0, 2.0, [0.0, 0.0, 0.0], [2.0, 0.0, 0.0])
    path = DesiredPath([phase])
    np.testing.assert_allclose(path.position(0.5), [0.5, 0.0, 0.0])
    with pytest.raises(ValueError):
        phase.from_position_world[0] = 1.0


# --------------------------------------------------------------------------------------------------
# Path validation
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (("p", "spline", 0.0, 1.0, P1, P1), "path phase 'p': kind must be one of"),
        (("p", "hold", 1.0, 1.0, P1), r"path phase 'p': end_s \(1.0\) must be greater"),
        (("p", "hold", 2.0, 1.0, P1), r"path phase 'p': end_s \(1.0\) must be greater"),
        (("p", "hold", math.nan, 1.0, P1), "path phase 'p': start_s must be finite"),
        (("p", "hold", 0.0, "late", P1), "path phase 'p': end_s must be a number"),
        (("p", "hold", 0.0, 1.0, (1.0, 2.0)), r"'p': from_position_world must have shape \(3,\)"),
        (("p", "linear", 0.0, 1.0, P1, (0, 0, math.inf)), "'p': to_position_world must be finite"),
        (("", "hold", 0.0, 1.0, P1), "name must be a non-empty string"),
    ],
)
def test_path_phase_validation(args, match) -> None:
    with pytest.raises(ConfigError, match=match):
        PathPhase(*args)


@pytest.mark.parametrize("kind", ["linear", "min_jerk"])
def test_moving_phase_needs_target(kind: str) -> None:
    with pytest.raises(
        ConfigError, match=f"path phase 'p': to_position_world is required for kind '{kind}'"
    ):
        PathPhase("p", kind, 0.0, 1.0, P1)  # type: ignore[arg-type]


def test_desired_path_validation() -> None:
    a = PathPhase("a", "hold", 0.0, 1.0, P1)
    b = PathPhase("b", "hold", 1.0, 2.0, P1)
    gap = PathPhase("gap", "hold", 1.1, 2.0, P1)
    overlap = PathPhase("overlap", "hold", 0.5, 2.0, P1)
    with pytest.raises(ConfigError, match="at least one phase"):
        DesiredPath(())
    with pytest.raises(ConfigError, match=r"path phase 'gap'.*leaves a gap after.*'a'"):
        DesiredPath((a, gap))
    with pytest.raises(ConfigError, match=r"path phase 'overlap'.*overlaps.*'a'"):
        DesiredPath((a, overlap))
    with pytest.raises(ConfigError, match=r"path phase 'a'.*overlaps.*'b'"):
        DesiredPath((b, a))  # unsorted
    with pytest.raises(ConfigError, match=r"path phase 'a'.*same name"):
        DesiredPath((a, PathPhase("a", "hold", 1.0, 2.0, P1)))
    with pytest.raises(ConfigError, match=r"phases\[1\] must be a PathPhase"):
        DesiredPath((a, "b"))  # type: ignore[arg-type]
    # Within the 1e-9 s contiguity tolerance.
    DesiredPath((a, PathPhase("c", "hold", 1.0 + 5e-10, 2.0, P1)))


@pytest.mark.parametrize(
    ("rotation", "match"),
    [
        (np.eye(2), r"must have shape \(3, 3\)"),
        (2.0 * np.eye(3), "must be a rotation matrix"),
        (np.diag([1.0, 1.0, -1.0]), "must be a rotation matrix"),
        (np.full((3, 3), math.nan), "must be a rotation matrix"),
        ([["a", 0, 0], [0, 1, 0], [0, 0, 1]], "must be a 3x3 matrix of numbers"),
    ],
)
def test_rotation_validation(rotation, match) -> None:
    with pytest.raises(ConfigError, match=match):
        DesiredPath((PathPhase("a", "hold", 0.0, 1.0, P1),), rotation)


def test_unknown_phase_bounds(paper_path: DesiredPath) -> None:
    with pytest.raises(ConfigError, match="no path phase named 'contact'; phases: approach"):
        paper_path.phase_bounds("contact")


# --------------------------------------------------------------------------------------------------
# Force command
# --------------------------------------------------------------------------------------------------


def test_paper_force_command_step() -> None:
    cmd = ForceCommand((1.0, 0.0, 0.0), ((2.0, 4.0, 10.0),))
    assert cmd.first_active_time_s == 2.0
    for t, expected in [(0.0, 0.0), (1.999, 0.0), (2.0, 10.0), (3.0, 10.0), (3.999, 10.0)]:
        assert cmd.magnitude_N(t) == expected
        assert cmd.is_active(t) == (expected > 0.0)
    for t in (4.0, 4.5, 10.0):
        assert cmd.magnitude_N(t) == 0.0
        assert not cmd.is_active(t)
    np.testing.assert_array_equal(cmd.vector_world(3.0), [10.0, 0.0, 0.0])
    np.testing.assert_array_equal(cmd.vector_world(5.0), np.zeros(3))
    # Default direction is +x.
    assert ForceCommand(segments=((2.0, 4.0, 10.0),)).vector_world(3.0).tolist() == [10, 0, 0]


def test_force_command_ramp() -> None:
    cmd = ForceCommand((2.0, 0.0, 0.0), ((2.0, 4.0, 10.0),), ramp_s=0.2)
    np.testing.assert_array_equal(cmd.direction_world, [1.0, 0.0, 0.0])
    assert cmd.ramp_s == 0.2
    assert cmd.magnitude_N(2.0) == 0.0
    assert cmd.is_active(2.0)
    assert cmd.magnitude_N(2.05) == pytest.approx(2.5)
    assert cmd.magnitude_N(2.1) == pytest.approx(5.0)
    assert cmd.magnitude_N(2.2) == pytest.approx(10.0)
    assert cmd.magnitude_N(3.0) == 10.0
    assert cmd.magnitude_N(3.8) == pytest.approx(10.0)
    assert cmd.magnitude_N(3.9) == pytest.approx(5.0)
    assert cmd.magnitude_N(3.99) == pytest.approx(0.5)
    assert cmd.magnitude_N(4.0) == 0.0
    np.testing.assert_allclose(cmd.vector_world(2.1), [5.0, 0.0, 0.0])


def test_force_command_segments_and_direction() -> None:
    d = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
    # Unsorted but touching segments are accepted and sorted.
    cmd = ForceCommand([1.0, 1.0, 0.0], [(3.0, 4.0, 5.0), (1.0, 3.0, 2.0)])
    assert cmd.segments == ((1.0, 3.0, 2.0), (3.0, 4.0, 5.0))
    assert cmd.first_active_time_s == 1.0
    np.testing.assert_allclose(cmd.direction_world, d)
    expected = {0.5: 0.0, 1.0: 2.0, 2.9: 2.0, 3.0: 5.0, 3.5: 5.0, 4.0: 0.0}
    for t, f in expected.items():
        assert cmd.magnitude_N(t) == f
    for t in (3.5, 0.5, 2.9, 4.0, 1.0, 3.0, 0.5):  # out of order: the cached index is no matter
        assert cmd.magnitude_N(t) == expected[t]
    np.testing.assert_allclose(cmd.vector_world(3.5), 5.0 * d)


def test_unloading_bound_spreads_each_decrease_over_the_time_before_it() -> None:
    # 10 N on [2, 4) s, then 4 N on [4, 5) s touching it, then 0: two decreases, one rise.
    cmd = ForceCommand((1.0, 0.0, 0.0), ((2.0, 4.0, 10.0), (4.0, 5.0, 4.0)))
    times = [1.0, 2.0, 3.7, 3.8, 3.9, 3.99, 4.0, 4.5, 4.85, 4.9, 5.0, 6.0]
    b = cmd.unloading_bound_N(times, 0.2)
    # the line from 10 N to 4 N over [3.8, 4.0), from 4 N to 0 over [4.8, 5.0); elsewhere F*
    expected = [0.0, 10.0, 10.0, 10.0, 7.0, 4.3, 4.0, 4.0, 3.0, 2.0, 0.0, 0.0]
    np.testing.assert_allclose(b, expected, rtol=0.0, atol=1e-12)
    assert np.all(b <= [cmd.magnitude_N(t) for t in times])
    # a rise is kept as it is; no segment: F* itself
    rise = ForceCommand(segments=((1.0, 2.0, 2.0), (2.0, 3.0, 6.0)))
    assert rise.unloading_bound_N([1.95, 2.0], 0.5).tolist() == [2.0, 6.0]
    assert ForceCommand().unloading_bound_N([0.0, 1.0], 0.2).tolist() == [0.0, 0.0]


def test_force_command_empty() -> None:
    cmd = ForceCommand()
    assert cmd.first_active_time_s is None
    assert cmd.segments == ()
    assert cmd.magnitude_N(1.0) == 0.0
    assert not cmd.is_active(1.0)
    np.testing.assert_array_equal(cmd.vector_world(1.0), np.zeros(3))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"direction_world": (0.0, 0.0, 0.0)}, "direction_world must be non-zero"),
        ({"direction_world": (1.0, 0.0)}, r"direction_world must have shape \(3,\)"),
        ({"direction_world": (math.nan, 0.0, 1.0)}, "direction_world must be finite"),
        ({"segments": ((2.0, 4.0, -1.0),)}, r"segments\[0\]: force_N must be >= 0"),
        ({"segments": ((2.0, 4.0, 10.0), (3.0, 5.0, 5.0))}, "segments overlap"),
        ({"segments": ((4.0, 2.0, 10.0),)}, r"segments\[0\]: end_s \(2.0\) must be greater"),
        ({"segments": ((2.0, 4.0),)}, r"segments\[0\] must be \(start_s, end_s, force_N\)"),
        ({"segments": ((2.0, math.inf, 1.0),)}, r"segments\[0\] end_s must be finite"),
        ({"ramp_s": -0.1}, "ramp_s must be >= 0"),
        ({"ramp_s": math.nan}, "ramp_s must be finite"),
        ({"segments": ((2.0, 2.3, 1.0),), "ramp_s": 0.2}, "two ramps of ramp_s = 0.2 s do not"),
    ],
)
def test_force_command_validation(kwargs, match) -> None:
    with pytest.raises(ConfigError, match=match):
        ForceCommand(**kwargs)
