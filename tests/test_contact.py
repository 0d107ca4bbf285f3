"""Tests of vampc.model.contact: unilateral spring-damper planes (Eq. 10, K_M = 0)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vampc.errors import ContactError
from vampc.model.contact import ContactPlane, Environment, find_contact_plane

K_S = 10000.0  # N/m, Section 5.1
K_D = 0.57  # Ns/m, Section 5.1


@pytest.fixture
def wall() -> ContactPlane:
    """The Section 5 wall at x = 1.5 m; free space is x < 1.5, the tool pushes along +x."""
    return ContactPlane((1.5, 0.0, 0.0), (-1.0, 0.0, 0.0), K_S, K_D)


# --------------------------------------------------------------------------------------------------
# ContactPlane
# --------------------------------------------------------------------------------------------------


def test_normal_is_normalised_and_arrays_read_only() -> None:
    plane = ContactPlane([0.0, 0.0, 1.0], [0.0, 0.0, 5.0], 100.0, 1.0)
    np.testing.assert_allclose(plane.normal_world, [0.0, 0.0, 1.0])
    assert plane.normal_world.dtype == np.float64
    assert plane.stiffness_N_per_m == 100.0
    assert isinstance(plane.damping_Ns_per_m, float)
    with pytest.raises(ValueError):
        plane.normal_world[0] = 1.0
    with pytest.raises(ValueError):
        plane.point_world[0] = 1.0


def test_penetration_sign_and_rate(wall: ContactPlane) -> None:
    assert wall.penetration_m(np.array([1.501, 0.4, 0.0])) == pytest.approx(1e-3)
    assert wall.penetration_m([1.49, 0.4, 0.0]) == pytest.approx(-0.01)
    assert wall.penetration_m((1.5, 3.0, -2.0)) == pytest.approx(0.0)
    # Moving along +x goes into the wall.
    assert wall.penetration_rate_m_s(np.array([0.2, 1.0, 0.0])) == pytest.approx(0.2)
    assert wall.penetration_rate_m_s([-0.2, 0.0, 0.0]) == pytest.approx(-0.2)


def test_no_force_out_of_contact(wall: ContactPlane) -> None:
    # In free space, even when moving quickly towards the wall.
    p = np.array([1.4, 0.4, 0.0])
    v = np.array([5.0, 0.0, 0.0])
    assert wall.normal_force_N(p, v) == 0.0
    np.testing.assert_array_equal(wall.force_on_environment(p, v), np.zeros(3))
    # Exactly on the surface.
    assert wall.normal_force_N(np.array([1.5, 0.4, 0.0]), v) == 0.0


def test_spring_force_inside(wall: ContactPlane) -> None:
    # 1 mm of penetration at rest is 10 N (Section 5).
    p = np.array([1.501, 0.4, 0.0])
    assert wall.normal_force_N(p, np.zeros(3)) == pytest.approx(10.0)
    # Tangential velocity does not change the normal force (frictionless).
    assert wall.normal_force_N(p, np.array([0.0, 0.5, 0.3])) == pytest.approx(10.0)


def test_damping_term(wall: ContactPlane) -> None:
    p = np.array([1.501, 0.4, 0.0])
    v_in = np.array([0.1, 0.0, 0.0])  # d_dot = +0.1 m/s
    assert wall.normal_force_N(p, v_in) == pytest.approx(K_S * 1e-3 + K_D * 0.1)
    v_out = np.array([-0.1, 0.0, 0.0])  # d_dot = -0.1 m/s, still pushing
    assert wall.normal_force_N(p, v_out) == pytest.approx(K_S * 1e-3 - K_D * 0.1)


def test_never_pulls_when_leaving_fast(wall: ContactPlane) -> None:
    p = np.array([1.501, 0.4, 0.0])
    v = np.array([-100.0, 0.0, 0.0])  # K d + D d_dot = 10 - 57 < 0
    assert K_S * 1e-3 + K_D * wall.penetration_rate_m_s(v) < 0.0
    assert wall.normal_force_N(p, v) == 0.0
    np.testing.assert_array_equal(wall.force_on_environment(p, v), np.zeros(3))


def test_force_direction_tool_pushes_wall_along_minus_normal() -> None:
    plane = ContactPlane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 1000.0, 0.0)  # floor, free space z > 0
    p = np.array([0.3, -0.2, -0.002])
    f = plane.force_on_environment(p, np.zeros(3))
    np.testing.assert_allclose(f, [0.0, 0.0, -2.0])
    # Section 5 wall: the tool pushes along +x, the command direction of the paper.
    wall = ContactPlane((1.5, 0.0, 0.0), (-1.0, 0.0, 0.0), K_S, K_D)
    np.testing.assert_allclose(wall.force_on_environment([1.501, 0.4, 0.0], [0, 0, 0]), [10, 0, 0])


def test_oblique_plane() -> None:
    n = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
    plane = ContactPlane((0.0, 0.0, 0.0), (1.0, 1.0, 0.0), 200.0, 0.0)
    p = -0.01 * n + np.array([0.3, -0.3, 0.1])  # 1 cm inside, shifted along the surface
    assert plane.penetration_m(p) == pytest.approx(0.01)
    np.testing.assert_allclose(plane.force_on_environment(p, np.zeros(3)), -2.0 * n)


def test_bad_query_shape_raises(wall: ContactPlane) -> None:
    with pytest.raises(ContactError, match=r"p_world must have shape \(3,\)"):
        wall.penetration_m(np.zeros(2))
    with pytest.raises(ContactError, match=r"v_world must have shape \(3,\)"):
        wall.normal_force_N(np.array([1.6, 0.0, 0.0]), np.zeros((3, 1)))


@pytest.mark.parametrize(
    ("point", "normal", "stiffness", "damping", "match"),
    [
        ((0, 0, 0), (0, 0, 0), 1.0, 0.0, "normal_world must be non-zero"),
        ((0, 0, 0), (0, 0, 1e-15), 1.0, 0.0, "normal_world must be non-zero"),
        ((0, 0, 0), (0, 0, math.nan), 1.0, 0.0, "normal_world must be finite"),
        ((0, 0, math.inf), (0, 0, 1), 1.0, 0.0, "point_world must be finite"),
        ((0, 0), (0, 0, 1), 1.0, 0.0, r"point_world must have shape \(3,\)"),
        ((0, 0, 0), (0, 0, 1, 0), 1.0, 0.0, r"normal_world must have shape \(3,\)"),
        ((0, 0, 0), ("a", 0, 1), 1.0, 0.0, "normal_world must be a 3-vector of numbers"),
        ((0, 0, 0), (0, 0, 1), -1.0, 0.0, "stiffness_N_per_m must be finite and >= 0"),
        ((0, 0, 0), (0, 0, 1), math.inf, 0.0, "stiffness_N_per_m must be finite and >= 0"),
        ((0, 0, 0), (0, 0, 1), 1.0, -0.1, "damping_Ns_per_m must be finite and >= 0"),
        ((0, 0, 0), (0, 0, 1), 1.0, math.nan, "damping_Ns_per_m must be finite and >= 0"),
        ((0, 0, 0), (0, 0, 1), "stiff", 0.0, "stiffness_N_per_m must be a number"),
    ],
)
def test_contact_plane_validation(point, normal, stiffness, damping, match) -> None:
    with pytest.raises(ContactError, match=match):
        ContactPlane(point, normal, stiffness, damping)


def test_contact_plane_is_frozen(wall: ContactPlane) -> None:
    with pytest.raises(AttributeError):
        wall.stiffness_N_per_m = 1.0  # type: ignore[misc]


# --------------------------------------------------------------------------------------------------
# Environment
# --------------------------------------------------------------------------------------------------


def test_empty_environment() -> None:
    env = Environment(())
    assert env.is_empty
    assert env.planes == ()
    p = np.array([1.0, 2.0, 3.0])
    np.testing.assert_array_equal(env.force_on_environment(p, p), np.zeros(3))
    assert env.normal_forces_N(p, p).shape == (0,)
    assert env.penetrations_m(p).shape == (0,)
    assert Environment().is_empty


def test_environment_sums_two_planes(wall: ContactPlane) -> None:
    floor = ContactPlane((0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 5000.0, 1.0)  # free space y > 0
    env = Environment([wall, floor])  # a list is accepted and stored as a tuple
    assert isinstance(env.planes, tuple)
    assert not env.is_empty
    p = np.array([1.502, -0.001, 0.0])
    v = np.array([0.0, -0.01, 0.0])  # sliding along the wall, into the floor
    np.testing.assert_allclose(env.penetrations_m(p), [0.002, 0.001])
    forces = env.normal_forces_N(p, v)
    np.testing.assert_allclose(forces, [20.0, 5.0 + 0.01])
    expected = wall.force_on_environment(p, v) + floor.force_on_environment(p, v)
    np.testing.assert_allclose(env.force_on_environment(p, v), expected)
    np.testing.assert_allclose(env.force_on_environment(p, v), [20.0, -5.01, 0.0])
    # Only one plane in contact.
    q = np.array([1.502, 0.1, 0.0])
    np.testing.assert_allclose(env.normal_forces_N(q, v), [20.0, 0.0])
    np.testing.assert_allclose(env.force_on_environment(q, v), [20.0, 0.0, 0.0])


def test_environment_never_pulls(wall: ContactPlane) -> None:
    env = Environment((wall,))
    p = np.array([1.501, 0.4, 0.0])
    v = np.array([-100.0, 0.0, 0.0])
    np.testing.assert_array_equal(env.normal_forces_N(p, v), [0.0])
    np.testing.assert_array_equal(env.force_on_environment(p, v), np.zeros(3))


def test_environment_matches_plane(wall: ContactPlane) -> None:
    env = Environment((wall,))
    rng = np.random.default_rng(1)
    for _ in range(20):
        p = np.array([1.5, 0.4, 0.0]) + rng.normal(0.0, 0.002, 3)
        v = rng.normal(0.0, 0.5, 3)
        np.testing.assert_allclose(
            env.force_on_environment(p, v), wall.force_on_environment(p, v), atol=1e-12
        )
        assert env.normal_forces_N(p, v)[0] == pytest.approx(wall.normal_force_N(p, v))


def test_environment_validation(wall: ContactPlane) -> None:
    with pytest.raises(ContactError, match=r"planes\[1\] must be a ContactPlane, got str"):
        Environment((wall, "wall"))  # type: ignore[arg-type]
    with pytest.raises(ContactError, match="must be a sequence of ContactPlane"):
        Environment(3.0)  # type: ignore[arg-type]
    with pytest.raises(ContactError, match=r"p_world must have shape \(3,\)"):
        Environment((wall,)).force_on_environment([1.0, 2.0], [0.0, 0.0, 0.0])


# --------------------------------------------------------------------------------------------------
# find_contact_plane
# --------------------------------------------------------------------------------------------------


def test_find_contact_plane_picks_the_most_anti_parallel_plane(wall: ContactPlane) -> None:
    floor = ContactPlane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), K_S, K_D)
    tilted = ContactPlane((1.4, 0.0, 0.0), (-1.0, 0.0, 0.2), K_S, K_D)  # cos -0.98 with +x
    env = Environment((floor, tilted, wall))
    assert find_contact_plane(env, np.array([1.0, 0.0, 0.0])) is wall
    assert find_contact_plane(env, [0.0, 0.0, -1.0]) is floor
    # cos(pi - 0.4 rad) = -0.921 < -0.9: along d; 0.5 rad (-0.878): not.
    assert find_contact_plane(Environment((wall,)), [math.cos(0.4), math.sin(0.4), 0.0]) is wall
    assert find_contact_plane(Environment((wall,)), [math.cos(0.5), math.sin(0.5), 0.0]) is None
    assert find_contact_plane(env, np.array([0.0, 1.0, 0.0])) is None
    assert find_contact_plane(Environment(), np.array([1.0, 0.0, 0.0])) is None
    with pytest.raises(ContactError, match="direction_world must have shape"):
        find_contact_plane(env, np.zeros(2))


def test_find_contact_plane_is_re_exported_by_the_predictor() -> None:
    from vampc.controllers.mpc import prediction

    assert prediction.find_contact_plane is find_contact_plane
