"""Tests of vampc.controllers.force_estimation: filter, tare, contact hysteresis, wall estimate.

Expectations are closed forms (the step and ramp responses of a first-order filter, the output
variance of filtered white noise) or the truth of a simulated wall (:class:`ContactPlane`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.signal import lfilter

from vampc.controllers.force_estimation import (
    ForceEstimate,
    ForceEstimationParams,
    ForceEstimator,
)
from vampc.errors import ConfigError, ContactError, ControllerError
from vampc.model.contact import ContactPlane, Environment

RATE_HZ = 1000.0
DT = 1.0 / RATE_HZ
WALL_X = 1.5  # m: the model's wall, free space x < 1.5, the tool pushes along +x
NORMAL = np.array([-1.0, 0.0, 0.0])
D = np.array([1.0, 0.0, 0.0])  # force direction, anti-parallel to the normal
K_PRIOR = 10000.0  # N/m, Section 5
DAMPING = 0.57  # Ns/m, Section 5


def model_environment(stiffness: float = K_PRIOR) -> Environment:
    return Environment((ContactPlane((WALL_X, 0.0, 0.0), NORMAL, stiffness, DAMPING),))


def at(x: float) -> np.ndarray:
    return np.array([x, 0.3, -0.1])


def estimator(**params: object) -> ForceEstimator:
    return ForceEstimator(model_environment(), ForceEstimationParams(**params), rate_Hz=RATE_HZ)  # type: ignore[arg-type]


def pole(cutoff_Hz: float, dt: float = DT) -> float:
    return math.exp(-2.0 * math.pi * cutoff_Hz * dt)


# --------------------------------------------------------------------------------------------------
# Parameters and construction
# --------------------------------------------------------------------------------------------------


def test_defaults_and_checks() -> None:
    p = ForceEstimationParams()
    assert (p.filter_cutoff_Hz, p.contact_on_N, p.contact_off_N) == (15.0, 0.3, 0.15)
    assert (p.free_space_clearance_m, p.tare_time_constant_s) == (0.02, 0.2)
    assert p.stiffness_estimation is True
    assert (p.estimator_forgetting_time_s, p.stiffness_bounds_ratio) == (1.0, 10.0)
    assert ForceEstimationParams(filter_cutoff_Hz=None).filter_cutoff_Hz is None
    with pytest.raises(ConfigError, match=r"contact_off_N.*below contact_on_N"):
        ForceEstimationParams(contact_on_N=0.3, contact_off_N=0.3)
    with pytest.raises(ConfigError, match=r"contact_off_N.*below contact_on_N"):
        ForceEstimationParams(contact_on_N=0.2, contact_off_N=0.25)
    with pytest.raises(ConfigError, match=r"stiffness_bounds_ratio.*>= 1"):
        ForceEstimationParams(stiffness_bounds_ratio=0.5)
    with pytest.raises(ConfigError, match="filter_cutoff_Hz"):
        ForceEstimationParams(filter_cutoff_Hz=0.0)
    with pytest.raises(ConfigError, match="stiffness_estimation"):
        ForceEstimationParams(stiffness_estimation=1)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="unknown parameter 'cutoff_Hz'"):
        ForceEstimationParams(cutoff_Hz=10.0)  # type: ignore[call-arg]


def test_constructor_checks() -> None:
    env, p = model_environment(), ForceEstimationParams()
    with pytest.raises(ControllerError, match="rate_Hz must be finite and > 0"):
        ForceEstimator(env, p, rate_Hz=0.0)
    with pytest.raises(ControllerError, match="rate_Hz must be a number"):
        ForceEstimator(env, p, rate_Hz=True)
    with pytest.raises(ControllerError, match="prior_stiffness_N_per_m must be finite and > 0"):
        ForceEstimator(env, p, prior_stiffness_N_per_m=-1.0, rate_Hz=RATE_HZ)
    with pytest.raises(ControllerError, match="params must be ForceEstimationParams"):
        ForceEstimator(env, {"contact_on_N": 0.3}, rate_Hz=RATE_HZ)  # type: ignore[arg-type]
    with pytest.raises(ControllerError, match="environment must be an Environment"):
        ForceEstimator((), p, rate_Hz=RATE_HZ)  # type: ignore[arg-type]


def test_update_checks() -> None:
    est = estimator()
    with pytest.raises(ControllerError, match="dt_s must be > 0"):
        est.update(np.zeros(3), True, at(1.4), D, 0.0)
    with pytest.raises(ContactError, match="force_world_N must have shape"):
        est.update(np.zeros(2), True, at(1.4), D, DT)
    with pytest.raises(ContactError, match="position_world must have shape"):
        est.update(np.zeros(3), True, np.zeros(4), D, DT)
    with pytest.raises(ControllerError, match="direction_world must be finite"):
        est.update(np.zeros(3), True, at(1.4), np.array([np.inf, 0.0, 0.0]), DT)
    # a non-finite sample would poison the filter and the tare: refused, naming the way out
    est.update(np.zeros(3), True, at(1.4), D, DT)
    before = est.estimate
    for bad in (np.inf, np.nan):
        with pytest.raises(ControllerError, match=r"finite.*force_valid=False"):
            est.update(np.array([0.0, bad, 0.0]), True, at(1.4), D, DT)
        assert est.estimate is before
        assert est.update(np.array([0.0, bad, 0.0]), False, at(1.4), D, DT) is before  # held
    assert est.update(np.zeros(3), True, at(1.4), D, DT).normal_force_N == 0.0
    soft = Environment((ContactPlane((WALL_X, 0, 0), NORMAL, 0.0, 0.0),))
    with pytest.raises(ControllerError, match="stiffness 0; give prior_stiffness_N_per_m"):
        ForceEstimator(soft, ForceEstimationParams(), rate_Hz=RATE_HZ).update(
            np.zeros(3), True, at(1.4), D, DT
        )


def test_estimate_is_read_only() -> None:
    e = estimator().update(np.array([0.1, 0.2, 0.3]), True, at(1.4), D, DT)
    assert isinstance(e, ForceEstimate)
    with pytest.raises(ValueError):
        e.force_world_N[0] = 1.0
    with pytest.raises(ValueError):
        e.bias_world_N[0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        e.in_contact = True  # type: ignore[misc]


# --------------------------------------------------------------------------------------------------
# Filter
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("cutoff_Hz", "dt"), [(15.0, DT), (40.0, DT), (15.0, 2.5e-3)])
def test_filter_step_response_is_the_closed_form(cutoff_Hz: float, dt: float) -> None:
    # 1 cm from the wall: no tare (not certainly free), no contact (step < contact_on_N along d).
    est = estimator(filter_cutoff_Hz=cutoff_Hz, stiffness_estimation=False)
    est.update(np.zeros(3), True, at(WALL_X - 0.01), D, dt)  # initialises the filter at 0
    step = np.array([0.25, -2.0, 0.5])
    for n in range(1, 200):
        e = est.update(step, True, at(WALL_X - 0.01), D, dt)
        expected = step * (1.0 - math.exp(-2.0 * math.pi * cutoff_Hz * n * dt))
        np.testing.assert_allclose(e.force_world_N, expected, rtol=1e-12, atol=1e-15)
        assert e.normal_force_N == pytest.approx(expected[0], rel=1e-12)
    assert not e.in_contact
    np.testing.assert_array_equal(e.bias_world_N, np.zeros(3))


def test_no_filter_passes_the_samples() -> None:
    est = estimator(filter_cutoff_Hz=None, stiffness_estimation=False)
    rng = np.random.default_rng(3)
    for _ in range(20):
        f = rng.normal(0.0, 0.1, 3)
        e = est.update(f, True, at(WALL_X - 0.01), D, DT)
        np.testing.assert_array_equal(e.force_world_N, f)


@pytest.mark.parametrize("cutoff_Hz", [15.0, 50.0])
def test_filtered_white_noise_has_the_closed_form_std(cutoff_Hz: float) -> None:
    sigma = 0.1
    est = estimator(filter_cutoff_Hz=cutoff_Hz, stiffness_estimation=False)
    rng = np.random.default_rng(7)
    samples = rng.normal(0.0, sigma, (60000, 3))
    out = np.array([est.update(f, True, at(WALL_X - 0.01), D, DT).force_world_N for f in samples])
    a = pole(cutoff_Hz)
    expected = sigma * math.sqrt((1.0 - a) / (1.0 + a))  # var of y = a y + (1 - a) x
    measured = out[1000:].std(axis=0)  # past the start-up transient
    # The output is correlated over ~(1 + a) / (1 - a) samples: ~3000 independent ones per
    # component, a 1.3 % standard error on the std; 6 % is more than 4 of them.
    np.testing.assert_allclose(measured, expected, rtol=0.06)
    # And far from the raw noise (a filter that does nothing would fail).
    assert np.all(measured < 0.5 * sigma)


# --------------------------------------------------------------------------------------------------
# Contact hysteresis
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("where", ["near the wall", "no plane along d"])
def test_noise_alone_never_makes_contact(where: str) -> None:
    est = estimator()
    rng = np.random.default_rng(11)
    direction = D if where == "near the wall" else np.array([0.0, 1.0, 0.0])
    position = at(WALL_X - 0.005)  # 5 mm out, inside the clearance: contact is possible
    for f in rng.normal(0.0, 0.3, (10000, 3)):  # 10 s at 1 kHz
        e = est.update(f, True, position, direction, DT)
        assert not e.in_contact
    assert e.has_contact_model == (where == "near the wall")


def test_ramp_turns_contact_on_and_off_once_at_the_thresholds() -> None:
    cutoff = 15.0
    est = estimator(filter_cutoff_Hz=cutoff, stiffness_estimation=False)
    up = np.linspace(0.0, 1.0, 1001)  # 1 N/s
    force = np.concatenate([up, np.ones(200), up[::-1], np.zeros(200)])
    a = pole(cutoff)
    filtered = lfilter([1.0 - a], [1.0, -a], force)  # y_k = a y_{k-1} + (1 - a) x_k, y_-1 = 0
    expected_on = int(np.argmax(filtered > 0.3))
    expected_off = expected_on + int(np.argmax(filtered[expected_on:] < 0.15))
    contact = np.array(
        [
            est.update(np.array([f, 0.0, 0.0]), True, at(WALL_X - 0.001), D, DT).in_contact
            for f in force
        ]
    )
    changes = np.flatnonzero(np.diff(contact.astype(int))) + 1
    np.testing.assert_array_equal(changes, [expected_on, expected_off])
    assert contact[expected_on] and not contact[expected_off]
    assert 0.15 < expected_off - expected_on - 1200 < 1000  # off on the way down, after the hold


def test_no_contact_beyond_the_clearance_even_with_a_large_force() -> None:
    # A force far from the modelled wall (a collision elsewhere, a bias step) is not this wall.
    est = estimator()
    for _ in range(100):  # tare at 0 in free space
        est.update(np.zeros(3), True, at(WALL_X - 0.05), D, DT)
    for _ in range(500):
        e = est.update(np.array([20.0, 0.0, 0.0]), True, at(WALL_X - 0.05), D, DT)
        assert not e.in_contact
    # The force is passed on (not tared away: above tare_max_force_N).
    assert e.normal_force_N == pytest.approx(20.0, rel=1e-6)
    np.testing.assert_array_equal(e.bias_world_N, np.zeros(3))
    # Closer than the clearance the same force is contact with this wall, which is then at least
    # as far out as the force says: 20 N / 10000 N/m = 2 mm into it.
    e = est.update(np.array([20.0, 0, 0]), True, at(WALL_X - 0.019), D, DT)
    assert e.in_contact
    assert e.penetration_m == pytest.approx(0.002)
    assert e.plane_offset_m == pytest.approx(0.021)
    # Moving out beyond the clearance from the estimated wall ends it, whatever the force.
    e = est.update(np.array([20.0, 0, 0]), True, at(WALL_X - 0.021 - 0.0201), D, DT)
    assert not e.in_contact and e.penetration_m < -0.02


def test_without_a_force_limit_a_far_force_is_tared_away() -> None:
    est = estimator(tare_max_force_N=None)
    for _ in range(100):
        est.update(np.zeros(3), True, at(WALL_X - 0.05), D, DT)
    for _ in range(2000):  # 10 tare time constants
        e = est.update(np.array([2.0, 0.0, 0.0]), True, at(WALL_X - 0.05), D, DT)
    assert e.bias_world_N[0] == pytest.approx(2.0, abs=1e-3)
    assert abs(e.normal_force_N) < 1e-3


# --------------------------------------------------------------------------------------------------
# Tare
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("bias", [(0.2, 0.0, 0.0), (-0.2, 0.1, -0.15)])
def test_tare_learns_the_bias_in_free_space_and_freezes_in_contact(bias: tuple) -> None:
    bias_N = np.array(bias)
    truth = ContactPlane((WALL_X, 0.0, 0.0), NORMAL, K_PRIOR, DAMPING)
    est = estimator()
    rng = np.random.default_rng(5)
    for _ in range(1000):  # 1 s, 5 cm from the wall
        e = est.update(bias_N + rng.normal(0.0, 0.1, 3), True, at(WALL_X - 0.05), D, DT)
    np.testing.assert_allclose(e.bias_world_N, bias_N, atol=0.02)
    assert e.noise_std_N == pytest.approx(0.1, rel=0.15)  # spread of the raw normal force
    # Approach at 20 mm/s and press 1 mm into the wall, hold 1 s.
    x, hold, errors, seen_contact, learnt = WALL_X - 0.05, 0, [], False, None
    while hold < 1000:
        v = 0.02 if x < WALL_X + 0.001 else 0.0
        x = min(x + v * DT, WALL_X + 0.001)
        hold += v == 0.0
        f_true = truth.force_on_environment(at(x), np.array([v, 0.0, 0.0]))
        previous = e.bias_world_N
        e = est.update(f_true + bias_N + rng.normal(0.0, 0.1, 3), True, at(x), D, DT)
        seen_contact |= e.in_contact
        if WALL_X - x < 0.02:  # closer than the clearance: frozen at its last free-space value
            learnt = previous if learnt is None else learnt
            np.testing.assert_array_equal(e.bias_world_N, learnt)
        else:
            np.testing.assert_allclose(e.bias_world_N, bias_N, atol=0.02)
        if hold > 100:
            errors.append(e.normal_force_N - truth.normal_force_N(at(x), np.zeros(3)))
    assert seen_contact and e.in_contact
    assert abs(float(np.mean(errors))) < 0.02  # the bias is subtracted (10 N pressed)


def test_tare_without_a_plane_follows_the_bias_out_of_contact() -> None:
    est = ForceEstimator(Environment(), ForceEstimationParams(), rate_Hz=RATE_HZ)
    rng = np.random.default_rng(8)
    bias = np.array([0.2, -0.2, 0.1])
    for _ in range(1000):
        e = est.update(bias + rng.normal(0.0, 0.1, 3), True, at(1.0), D, DT)
    np.testing.assert_allclose(e.bias_world_N, bias, atol=0.02)
    assert not e.has_contact_model and e.penetration_m == -math.inf
    assert math.isnan(e.stiffness_N_per_m)  # no plane, no prior


# --------------------------------------------------------------------------------------------------
# Wall estimation
# --------------------------------------------------------------------------------------------------


def probe(
    est: ForceEstimator,
    truth: ContactPlane,
    depth_m: float,
    *,
    start_x: float = WALL_X - 0.03,
    speed_m_s: float = 0.01,
    hold_s: float = 1.0,
    noise_N: float = 0.1,
    seed: int = 0,
) -> list[tuple[float, float, float, ForceEstimate]]:
    """Move from ``start_x`` (50 mm/s until 1 mm before the true wall, then ``speed_m_s``) to
    ``depth_m`` into the true wall, hold; (t, x, true penetration, estimate) per sample."""
    rng = np.random.default_rng(seed)
    wall = truth.point_world[0]
    x, t, held, out = start_x, 0.0, 0.0, []
    while held < hold_s:
        v = 0.05 if x < wall - 0.001 else speed_m_s
        if x >= wall + depth_m:
            v, held = 0.0, held + DT
        x = min(x + v * DT, wall + depth_m)
        velocity = np.array([v, 0.0, 0.0])
        f = truth.force_on_environment(at(x), velocity) + rng.normal(0.0, noise_N, 3)
        out.append((t, x, truth.penetration_m(at(x)), est.update(f, True, at(x), D, DT)))
        t += DT
    return out


@pytest.mark.parametrize("k_true", [3000.0, 30000.0])
@pytest.mark.parametrize("shift_m", [0.0, 0.002])  # true wall 2 mm closer than the model
def test_estimate_converges_on_a_known_wall(k_true: float, shift_m: float) -> None:
    truth = ContactPlane((WALL_X - shift_m, 0.0, 0.0), NORMAL, k_true, DAMPING)
    est = estimator()
    samples = probe(est, truth, 0.002)
    first = next(i for i, s in enumerate(samples) if s[3].in_contact)
    t0 = samples[first][0]
    assert samples[first - 1][3].stiffness_N_per_m == K_PRIOR  # the prior until contact
    late = [s for s in samples if s[0] >= t0 + 0.3]
    assert all(s[3].in_contact for s in samples[first:])
    # In contact the estimated wall is never behind the tool (the ratchet is for free space).
    assert all(s[3].penetration_m > 0.0 for s in samples[first:])
    for _, _, true_penetration, e in late:
        assert e.stiffness_N_per_m == pytest.approx(k_true, rel=0.1)
        assert e.plane_offset_m == pytest.approx(shift_m, abs=5e-5)
        assert e.penetration_m == pytest.approx(true_penetration, abs=5e-5)
        assert e.stiffness_std_N_per_m < 0.1 * e.stiffness_N_per_m


@pytest.mark.parametrize("k_true", [3000.0, 30000.0])
def test_the_stiffness_is_not_used_before_the_data_determine_it(k_true: float) -> None:
    # A slow first contact (2 mm/s) with 0.3 N of noise: the reported stiffness goes from the
    # prior towards the truth without overshooting it by more than the tolerance.
    truth = ContactPlane((WALL_X, 0.0, 0.0), NORMAL, k_true, DAMPING)
    for seed in range(6):
        est = estimator()
        samples = probe(est, truth, 0.001, speed_m_s=0.002, noise_N=0.3, seed=seed, hold_s=0.3)
        k = np.array([s[3].stiffness_N_per_m for s in samples])
        lo, hi = sorted((K_PRIOR, k_true))
        assert np.all(k >= 0.8 * lo) and np.all(k <= 1.2 * hi)
        assert k[-1] == pytest.approx(k_true, rel=0.1)


def test_a_long_hold_forgets_the_slope_but_keeps_the_reported_wall() -> None:
    # 10 s (10 forgetting times) pressed still: the samples say nothing about the slope, whose
    # information decays; the stiffness last determined is kept, the fitted force stays right.
    truth = ContactPlane((WALL_X, 0.0, 0.0), NORMAL, 3000.0, DAMPING)
    samples = probe(estimator(), truth, 0.002, hold_s=10.0)
    early = next(e for t, _, _, e in samples if t > samples[-1][0] - 9.0)
    assert early.stiffness_std_N_per_m < 0.05 * 3000.0
    _, x, true_penetration, e = samples[-1]
    assert e.stiffness_std_N_per_m > 0.05 * 3000.0  # forgotten: not trusted any more
    assert e.stiffness_N_per_m == pytest.approx(3000.0, rel=0.05)  # but still reported
    fitted = e.stiffness_N_per_m * (x - WALL_X + e.plane_offset_m)
    assert fitted == pytest.approx(3000.0 * true_penetration, abs=0.05)
    assert e.penetration_m == pytest.approx(true_penetration, abs=2e-5)


def test_release_and_new_contact_keep_the_estimate() -> None:
    # Leaving the wall at 50 mm/s: the filtered force lags the exit by a few filter time
    # constants, samples the linear model cannot explain; they must not enter the estimate.
    truth = ContactPlane((WALL_X, 0.0, 0.0), NORMAL, 3000.0, DAMPING)
    est = estimator()
    probe(est, truth, 0.002, hold_s=0.5)
    rng = np.random.default_rng(9)
    x = WALL_X + 0.002
    while x > WALL_X - 0.005:
        x -= 0.05 * DT
        velocity = np.array([-0.05, 0.0, 0.0])
        f = truth.force_on_environment(at(x), velocity) + rng.normal(0.0, 0.1, 3)
        e = est.update(f, True, at(x), D, DT)
        assert e.stiffness_N_per_m == pytest.approx(3000.0, rel=0.1)
        assert e.plane_offset_m == pytest.approx(0.0, abs=1e-4)
    assert not e.in_contact
    # Coming back: until the force is felt the ratchet keeps the wall at the tool (the force
    # lags and needs contact_on_N: 0.3 N / 3000 N/m = 0.1 mm); from 50 ms into the contact the
    # estimate is the first contact's again.
    samples = probe(est, truth, 0.001, start_x=x, hold_s=0.5, seed=2)
    t0 = next(t for t, _, _, e in samples if e.in_contact)
    for t, x, _, e in samples:
        assert e.stiffness_N_per_m == pytest.approx(3000.0, rel=0.1)
        if t > t0 + 0.05:
            assert e.plane_offset_m == pytest.approx(0.0, abs=1e-4)
        elif not e.in_contact:
            assert -max(0.0, x - WALL_X) - 1e-5 <= e.plane_offset_m <= 1e-4


def test_free_space_moves_the_plane_out_ratchet() -> None:
    # The true wall is 5 mm deeper than the model: the tool passes the model's plane unopposed.
    truth = ContactPlane((WALL_X + 0.005, 0.0, 0.0), NORMAL, 3000.0, DAMPING)
    est = estimator()
    samples = probe(est, truth, 0.002)
    for _, x, _, e in samples:
        if not e.in_contact:
            assert e.penetration_m <= 0.0
            assert e.plane_offset_m <= min(0.0, -(x - WALL_X))
    just_before = next(s for s in samples if s[3].in_contact)
    assert just_before[3].plane_offset_m < -0.0049
    end = samples[-1][3]
    assert end.plane_offset_m == pytest.approx(-0.005, abs=5e-5)
    assert end.stiffness_N_per_m == pytest.approx(3000.0, rel=0.1)


@pytest.mark.parametrize("speed_m_s", [0.01, 0.02])
def test_a_wall_found_past_the_ratchet_is_learnt_without_a_dip(speed_m_s: float) -> None:
    # The true wall 5 mm deeper than the model, as stiff as the prior: the tool moves the wall
    # out with it (the ratchet) and meets the real one. The regressors filtered while the wall
    # moved belong to no fixed wall; kept, they made the estimate dip (in the closed loop of the
    # robustness table's "wall model 5 mm nearer" row to 60 % of the truth, for tens of ms).
    truth = ContactPlane((WALL_X + 0.005, 0.0, 0.0), NORMAL, K_PRIOR, DAMPING)
    for seed in range(3):
        est = estimator()
        samples = probe(est, truth, 0.001, speed_m_s=speed_m_s, seed=seed, hold_s=0.3)
        contact = [e for *_, e in samples if e.in_contact]
        assert contact
        k = np.array([e.stiffness_N_per_m for e in contact])
        assert np.all(np.abs(k / K_PRIOR - 1.0) < 0.05)
        assert contact[-1].plane_offset_m == pytest.approx(-0.005, abs=5e-5)


def test_stiffness_is_clamped_keeping_the_fitted_force() -> None:
    truth = ContactPlane((WALL_X, 0.0, 0.0), NORMAL, 300.0, DAMPING)  # 1/33 of the prior
    est = estimator()
    samples = probe(est, truth, 0.004, noise_N=0.02)
    _, x, true_penetration, e = samples[-1]
    assert e.stiffness_N_per_m == pytest.approx(K_PRIOR / 10.0)  # the lower bound
    model_penetration = x - WALL_X
    fitted = e.stiffness_N_per_m * (model_penetration + e.plane_offset_m)
    assert fitted == pytest.approx(300.0 * true_penetration, abs=0.05)


def test_without_estimation_the_model_wall_is_reported() -> None:
    truth = ContactPlane((WALL_X + 0.005, 0.0, 0.0), NORMAL, 3000.0, DAMPING)
    est = estimator(stiffness_estimation=False)
    for _, x, _, e in probe(est, truth, 0.002, hold_s=0.2):
        assert e.stiffness_N_per_m == K_PRIOR and e.plane_offset_m == 0.0
        assert e.penetration_m == pytest.approx(x - WALL_X, abs=1e-12)
    assert e.in_contact


def test_prior_given_or_the_planes() -> None:
    env = model_environment(stiffness=7000.0)
    own = ForceEstimator(env, ForceEstimationParams(), rate_Hz=RATE_HZ)
    given = ForceEstimator(
        env, ForceEstimationParams(), prior_stiffness_N_per_m=12000.0, rate_Hz=RATE_HZ
    )
    assert own.update(np.zeros(3), True, at(1.4), D, DT).stiffness_N_per_m == 7000.0
    assert given.update(np.zeros(3), True, at(1.4), D, DT).stiffness_N_per_m == 12000.0
    assert own.plane is env.planes[0]
    assert own.penetration_at_m(at(1.49)) == pytest.approx(-0.01)


def test_a_new_plane_restarts_the_wall_estimate() -> None:
    floor = ContactPlane((0.0, 0.0, 0.2), (0.0, 0.0, 1.0), 5000.0, DAMPING)
    env = Environment((model_environment().planes[0], floor))
    est = ForceEstimator(env, ForceEstimationParams(), rate_Hz=RATE_HZ)
    truth = ContactPlane((WALL_X, 0.0, 0.0), NORMAL, 3000.0, DAMPING)
    samples = probe(est, truth, 0.002, hold_s=0.5)
    assert samples[-1][3].stiffness_N_per_m == pytest.approx(3000.0, rel=0.1)
    learnt = samples[-1][3]
    # No force direction for a while (no contact model): the wall estimate is kept.
    e = est.update(np.zeros(3), True, at(WALL_X - 0.05), np.zeros(3), DT)
    assert not e.has_contact_model and e.penetration_m == -math.inf
    e = est.update(np.zeros(3), True, at(WALL_X - 0.05), D, DT)
    assert e.has_contact_model and e.stiffness_N_per_m == learnt.stiffness_N_per_m
    assert e.plane_offset_m == learnt.plane_offset_m
    down = np.array([0.0, 0.0, -2.0])  # pushes on the floor; d is normalised
    e = est.update(np.zeros(3), True, np.array([1.0, 0.0, 0.25]), down, DT)
    assert est.plane is floor
    assert (e.stiffness_N_per_m, e.plane_offset_m, e.in_contact) == (5000.0, 0.0, False)
    assert e.penetration_m == pytest.approx(-0.05)


# --------------------------------------------------------------------------------------------------
# Dropout, reset
# --------------------------------------------------------------------------------------------------


def test_dropout_holds_everything() -> None:
    truth = ContactPlane((WALL_X, 0.0, 0.0), NORMAL, 3000.0, DAMPING)
    path = [x for _, x, _, _ in probe(estimator(), truth, 0.002, hold_s=0.2)]
    rng = np.random.default_rng(4)
    forces = [truth.force_on_environment(at(x), np.zeros(3)) + rng.normal(0, 0.1, 3) for x in path]
    reference, dropped = estimator(), estimator()
    for i, (x, f) in enumerate(zip(path, forces, strict=True)):
        if i % 7 == 3:  # a dropout (garbage force, position and direction) before every 7th
            held = dropped.estimate
            assert dropped.update(np.full(3, 1e6), False, at(x + 1.0), -D, DT) is held
        r = reference.update(f, True, at(x), D, DT)
        e = dropped.update(f, True, at(x), D, DT)
    # The dropouts moved nothing: the same samples give the same estimate, bit for bit.
    assert r.in_contact and e.in_contact
    for field in dataclasses.fields(ForceEstimate):
        np.testing.assert_array_equal(getattr(e, field.name), getattr(r, field.name))


def test_reset_forgets_everything() -> None:
    truth = ContactPlane((WALL_X, 0.0, 0.0), NORMAL, 3000.0, DAMPING)
    est = estimator()
    probe(est, truth, 0.002, hold_s=0.5)
    assert est.estimate.in_contact
    est.reset()
    e = est.estimate
    assert (e.in_contact, e.plane_offset_m, e.penetration_m) == (False, 0.0, -math.inf)
    assert math.isnan(e.stiffness_N_per_m)  # no plane yet (the direction comes with a sample)
    np.testing.assert_array_equal(e.bias_world_N, np.zeros(3))
    assert est.plane is None
    first = est.update(np.array([0.3, 0.0, 0.0]), True, at(1.4), D, DT)
    np.testing.assert_array_equal(first.bias_world_N, [0.3, 0.0, 0.0])  # a tare at start
    assert (first.stiffness_N_per_m, first.in_contact) == (K_PRIOR, False)
