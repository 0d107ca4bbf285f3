"""Tests of vampc.controllers.force_reference: force tracking with the bound as a safety limit."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest
from paper_case import Q_P1
from test_admittance import make_obs, paper_context

from vampc.controllers.admittance import translation_image_map
from vampc.controllers.base import ControllerContext
from vampc.controllers.force_reference import (
    ForceReference,
    ForceReferenceParams,
    approach_speed_m_s,
    arrival_penetration_m,
    correction_step_m,
    force_mode_penetration_m,
    free_mode_penetration_m,
    rate_limited_penetration_m,
)
from vampc.errors import ConfigError

DT_S = 1e-3
K_N_PER_M = 10000.0


@dataclass(frozen=True)
class Contact:
    """A hand-made contact estimate (the ContactEstimate protocol)."""

    normal_force_N: float = 0.0
    in_contact: bool = False
    penetration_m: float = 0.0
    stiffness_N_per_m: float = K_N_PER_M
    plane_offset_m: float = 0.0


@pytest.fixture(scope="module")
def ctx() -> ControllerContext:
    return paper_context()


def make(ctx: ControllerContext, **params) -> ForceReference:
    return ForceReference(ctx, ForceReferenceParams(**params))


def settle(ref: ForceReference, ctx, force_N: float, contact: Contact, steps: int = 3000):
    position = ctx.robot.ee_position(Q_P1)
    obs = make_obs(ctx, Q_P1, (0.0, 0.0, 0.0), force_N)
    for _ in range(steps):
        ref.update(obs, DT_S, contact, position)
    return obs, position


def test_pure_functions_match_their_formulas() -> None:
    assert force_mode_penetration_m(10.0, 1e4, 2e-4, -1.0, feedforward=True) == pytest.approx(
        1.2e-3
    )
    assert force_mode_penetration_m(10.0, 1e4, 2e-4, -1e-3, feedforward=False) == pytest.approx(
        -0.8e-3
    )
    assert free_mode_penetration_m(0.004, 0.001) == -0.001
    assert free_mode_penetration_m(-0.05, 0.001) == -0.05
    # e_a += dt e_f / (k T): 1 N for 1 ms at k = 1e4, T = 0.5 s -> 2e-7 m
    step = correction_step_m(0.0, 1.0, 1e4, 1e-3, 0.5, 5.0, hold_increase=False)
    assert step == pytest.approx(2e-7)
    assert correction_step_m(0.0, 1.0, 1e4, 1e-3, 0.5, 5.0, hold_increase=True) == 0.0
    assert correction_step_m(0.0, -1.0, 1e4, 1e-3, 0.5, 5.0, hold_increase=True) < 0.0
    assert correction_step_m(4.9e-4, 1e3, 1e4, 1e-3, 0.5, 5.0, hold_increase=False) == 5e-4
    # within the band: the landing speed; far away: (dist - band) / T more
    near = rate_limited_penetration_m(-1e-3, 1.0, 0.01, 1e-3, 5e-3, 0.1)
    assert near == pytest.approx(-0.99e-3)
    far = rate_limited_penetration_m(-0.105, 0.0, 0.01, 1e-3, 5e-3, 0.1)
    assert far == pytest.approx(-0.105 + (0.01 + 0.1 / 0.1) * 1e-3)
    assert rate_limited_penetration_m(0.0, -1.0, 0.01, 1e-3) == -1.0  # letting go: at once
    # force mode: min(v, F_d / (k T_r)); 10 N at 1e4 N/m in 50 ms: 2 cm/s, 5 N: 1 cm/s
    assert approach_speed_m_s(0.015, 10.0, 1e4, 0.05) == 0.015
    assert approach_speed_m_s(0.015, 5.0, 1e4, 0.05) == pytest.approx(0.01)
    # arrival: the exact first-order step towards a deeper target, a shallower one at once
    assert arrival_penetration_m(0.0, 1e-3, 1e-3, 0.05) == pytest.approx(
        1e-3 * (1.0 - math.exp(-0.02))
    )
    assert arrival_penetration_m(2e-3, 1e-3, 1e-3, 0.05) == 1e-3


def test_free_mode_keeps_the_standoff_and_no_offset_far_from_the_wall(ctx) -> None:
    ref = make(ctx, release_standoff_m=0.002)
    obs, position = settle(ref, ctx, 0.0, Contact(penetration_m=0.0))  # desired point on the wall
    assert ref.reference_penetration_m == pytest.approx(-0.002)
    offset = ref.update(obs, DT_S, Contact(penetration_m=0.0), position)
    # e_s = J_s J^+ d e_p with e_p = -2 mm along d = +x
    image_map = translation_image_map(ctx.features.jacobian(Q_P1), ctx.robot.ee_jacobian(Q_P1))
    np.testing.assert_allclose(offset, image_map @ np.array([-0.002, 0.0, 0.0]), rtol=1e-12)
    # a desired point 5 cm out of the wall: no offset at all (the paper's free-space reference)
    far = make(ctx)
    out = far.update(obs, DT_S, Contact(penetration_m=-0.05), position)
    assert not np.any(out)


def test_the_reference_starts_at_the_tool_and_lands_slowly_in_the_band(ctx) -> None:
    ref = make(ctx, landing_speed_m_s=0.003, landing_band_m=0.005, landing_time_constant_s=0.2)
    obs = make_obs(ctx, Q_P1, (0.0, 0.0, 0.0), 0.0)  # the desired point on the wall
    position = ctx.robot.ee_position(Q_P1) - np.array([0.1, 0.0, 0.0])  # the tool 10 cm out
    ref.update(obs, DT_S, Contact(penetration_m=-0.1), position)
    assert ref.reference_penetration_m == pytest.approx(-0.1, abs=1e-3)  # starts at the tool
    values = []
    for _ in range(3000):
        ref.update(obs, DT_S, Contact(penetration_m=-0.1), position)
        values.append(ref.reference_penetration_m)
    v = np.asarray(values)
    steps = np.diff(v) / DT_S
    inside = v[:-1] >= -0.005  # steps that start within the band
    assert np.all(steps[inside] <= 0.003 + 1e-9)  # within 5 mm of the wall: at most 3 mm/s
    assert steps[0] > 0.3  # 10 cm out: (0.1 - 0.005) / 0.2 s = 0.475 m/s
    assert v[-1] == pytest.approx(-0.001)  # the standoff, reached


def test_force_mode_ramps_to_the_feedforward_penetration_at_the_approach_speed(ctx) -> None:
    ref = make(ctx, approach_speed_m_s=0.01, seek_lead_m=0.0)
    settle(ref, ctx, 0.0, Contact(penetration_m=0.0))
    assert ref.reference_penetration_m == pytest.approx(-1e-3)
    position = ctx.robot.ee_position(Q_P1)
    pressed = make_obs(ctx, Q_P1, (0.0, 0.0, 0.0), 10.0)
    values = []
    for _ in range(400):
        ref.update(pressed, DT_S, Contact(penetration_m=0.0), position)  # not in contact yet
        values.append(ref.reference_penetration_m)
    assert np.all(np.diff(values) <= 0.01 * DT_S + 1e-15)
    assert values[-1] == pytest.approx(10.0 / K_N_PER_M)  # F_d / k after (1 + 1) mm / 1 cm/s
    assert ref.correction_m == 0.0  # no integration out of contact (no windup on the way)


def test_out_of_contact_the_reference_seeks_the_wall_ahead_of_the_tool(ctx) -> None:
    ref = make(ctx, seek_lead_m=0.003)
    settle(ref, ctx, 10.0, Contact(penetration_m=0.0))  # no contact where the wall should be
    assert ref.reference_penetration_m == pytest.approx(0.003)
    settle(ref, ctx, 10.0, Contact(10.0, True, 1e-3))  # in contact: back to F_d / k
    assert ref.reference_penetration_m == pytest.approx(1e-3)


def test_contact_onset_restarts_the_reference_from_the_tool(ctx) -> None:
    # Seeking a farther wall the reference leads the tool by 3 mm; at contact (the tool 0.2 mm
    # in) it restarts from the tool, then grows at most at the approach speed and arrives at
    # F_d / k with the arrival time constant, never past it.
    ref = make(ctx, seek_lead_m=0.003, approach_speed_m_s=0.015, arrival_time_constant_s=0.05)
    obs, position = settle(ref, ctx, 10.0, Contact(penetration_m=0.0))
    assert ref.reference_penetration_m == pytest.approx(0.003)
    values = []
    for _ in range(400):
        ref.update(obs, DT_S, Contact(2.0, True, 0.2e-3), position)
        values.append(ref.reference_penetration_m)
    v = np.asarray(values)
    assert v[0] <= 0.2e-3 + 0.015 * DT_S
    assert np.all(np.diff(v) <= 0.015 * DT_S + 1e-15)
    assert np.all(np.diff(v) >= 0.0) and np.all(v <= 10.0 / K_N_PER_M)
    assert v[-1] == pytest.approx(10.0 / K_N_PER_M, rel=1e-3)


def test_a_small_force_is_approached_slowly(ctx) -> None:
    # 5 N at 1e4 N/m: at most 5 / (1e4 * 0.05) = 1 cm/s, below the 1.5 cm/s approach speed.
    ref = make(ctx, approach_speed_m_s=0.015, approach_force_rise_time_s=0.05, seek_lead_m=0.0)
    obs, position = settle(ref, ctx, 0.0, Contact(penetration_m=-0.001))
    values = []
    for _ in range(50):
        ref.update(replace(obs, force_command_N=5.0), DT_S, Contact(penetration_m=-0.001), position)
        values.append(ref.reference_penetration_m)
    np.testing.assert_allclose(np.diff(values), 0.01 * DT_S, rtol=1e-9)


def test_the_reference_is_a_point_in_the_world(ctx) -> None:
    # Pressing at F_d / k = 1 mm; the wall estimate moves 2 mm deeper (the tool stays): the
    # reference stays where it is in the world, 1 mm out of the moved wall, and ramps from there.
    ref = make(ctx, approach_speed_m_s=0.015)
    obs, position = settle(ref, ctx, 10.0, Contact(10.0, True, 1e-3))
    assert ref.reference_penetration_m == pytest.approx(1e-3)
    moved = Contact(10.0, True, 1e-3 - 0.002, plane_offset_m=-0.002)
    ref.update(obs, DT_S, moved, position)
    assert -1e-3 < ref.reference_penetration_m <= -1e-3 + 0.015 * DT_S


def test_correction_integrates_in_contact_and_is_limited(ctx) -> None:
    ref = make(ctx, correction_time_constant_s=0.5, correction_limit_N=2.0)
    obs, position = settle(ref, ctx, 10.0, Contact(10.0, True, 1e-3))  # ramp done, e_f = 0
    assert ref.correction_m == 0.0
    for _ in range(100):  # the wall gives only 9 N at the tool's position: e_f = 1 N
        ref.update(obs, DT_S, Contact(9.0, True, ref.reference_penetration_m), position)
    assert ref.correction_m == pytest.approx(100 * DT_S * 1.0 / (K_N_PER_M * 0.5))
    for _ in range(20000):  # a wall that never gives more: the correction stops at the limit
        ref.update(obs, DT_S, Contact(9.0, True, ref.reference_penetration_m), position)
    assert ref.correction_m == pytest.approx(2.0 / K_N_PER_M)
    assert ref.reference_penetration_m == pytest.approx(12.0 / K_N_PER_M)


def test_correction_does_not_grow_while_the_tool_is_still_arriving(ctx) -> None:
    ref = make(ctx, correction_gate_speed_m_s=0.002)
    obs, position = settle(ref, ctx, 10.0, Contact(10.0, True, 1e-3))
    # the tool moving in at 5 mm/s with 8 N: e_f > 0 but nothing is integrated
    pen = 0.8e-3
    for _ in range(40):
        pen += 0.005 * DT_S
        ref.update(obs, DT_S, Contact(8.0, True, pen), position)
    assert ref.correction_m == 0.0
    # at rest, short of the force: the correction grows (a steady tracking error is the model's)
    ref.update(obs, DT_S, Contact(8.0, True, pen), position)
    assert ref.correction_m > 0.0
    # above F_d the correction decreases at once, even while arriving (nothing to unwind)
    before = ref.correction_m
    ref.update(obs, DT_S, Contact(10.6, True, pen + 0.01 * DT_S), position)
    assert ref.correction_m < before


def test_release_resets_the_correction_and_retreats_at_once(ctx) -> None:
    ref = make(ctx)
    obs, position = settle(ref, ctx, 10.0, Contact(10.0, True, 1e-3))
    for _ in range(500):
        ref.update(obs, DT_S, Contact(9.5, True, ref.reference_penetration_m), position)
    assert ref.correction_m > 0.0
    released = make_obs(ctx, Q_P1, (0.0, 0.0, 0.0), 0.0)
    ref.update(released, DT_S, Contact(9.5, True, 0.95e-3), position)
    assert ref.correction_m == 0.0
    # the reference is 1 mm out of the estimated wall in one sample
    assert ref.reference_penetration_m == pytest.approx(-1e-3)


def test_stale_force_sample_does_not_integrate(ctx) -> None:
    ref = make(ctx)
    settle(ref, ctx, 10.0, Contact(10.0, True, 1e-3))
    position = ctx.robot.ee_position(Q_P1)
    obs = replace(make_obs(ctx, Q_P1, (0.0, 0.0, 0.0), 10.0), force_valid=False)
    ref.update(obs, DT_S, Contact(5.0, True, 1e-3), position)
    assert ref.correction_m == 0.0


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("release_standoff_m", -0.001, "release_standoff_m"),
        ("approach_speed_m_s", 0.0, "approach_speed_m_s"),
        ("correction_time_constant_s", 0.0, "correction_time_constant_s"),
        ("landing_band_m", -1.0, "landing_band_m"),
        ("feedforward", "yes", "feedforward"),
    ],
)
def test_bad_parameters_are_refused_naming_the_key(key, value, match) -> None:
    with pytest.raises(ConfigError, match=match):
        ForceReferenceParams(**{key: value})
