"""Tests of vampc.sim.sensors: the force and camera sensors (rates, hold, seeded noise)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from paper_case import Q_START, paper_features

from vampc.errors import CameraError, ContactError
from vampc.model.robot import RobotModel
from vampc.sim.sensors import CameraSensor, ForceSensor

# --------------------------------------------------------------------------------------------------
# ForceSensor
# --------------------------------------------------------------------------------------------------


def test_sensor_ideal_returns_true_force() -> None:
    sensor = ForceSensor()
    f = np.array([1.0, -2.0, 3.0])
    m = sensor.sample(0.0, f)
    np.testing.assert_array_equal(m, f)
    assert sensor.last_sample_time_s == 0.0
    with pytest.raises(ValueError):
        m[0] = 0.0  # read-only


def test_sensor_holds_between_samples() -> None:
    sensor = ForceSensor(rate_Hz=100.0)
    m0 = sensor.sample(0.0, [1.0, 0.0, 0.0])
    # Between samples the force is not read; the last measurement is held.
    m1 = sensor.sample(0.004, [2.0, 0.0, 0.0])
    m2 = sensor.sample(0.0099, [3.0, 0.0, 0.0])
    assert m1 is m0 and m2 is m0
    np.testing.assert_array_equal(m2, [1.0, 0.0, 0.0])
    m3 = sensor.sample(0.01, [4.0, 0.0, 0.0])
    np.testing.assert_array_equal(m3, [4.0, 0.0, 0.0])
    assert sensor.last_sample_time_s == pytest.approx(0.01)
    # A time jump over several periods takes one sample, aligned to the grid.
    m4 = sensor.sample(0.0537, [5.0, 0.0, 0.0])
    np.testing.assert_array_equal(m4, [5.0, 0.0, 0.0])
    assert sensor.last_sample_time_s == pytest.approx(0.05)
    np.testing.assert_array_equal(sensor.sample(0.0599, [6.0, 0.0, 0.0]), m4)
    np.testing.assert_array_equal(sensor.sample(0.06, [6.0, 0.0, 0.0]), [6.0, 0.0, 0.0])


def test_sensor_sample_grid_robust_to_rounding() -> None:
    """Accumulated 1 ms steps (0.1 + 0.1 + ... drifts) sample exactly every step at 1 kHz."""
    sensor = ForceSensor(rate_Hz=1000.0)
    t = 0.0
    for k in range(3000):
        m = sensor.sample(t, [float(k), 0.0, 0.0])
        assert m[0] == float(k)
        t += 0.001
    # A 250 Hz sensor read by a 1 kHz loop samples every 4th step.
    slow = ForceSensor(rate_Hz=250.0)
    values = [slow.sample(k * 0.001, [float(k), 0.0, 0.0])[0] for k in range(12)]
    assert values == [0, 0, 0, 0, 4, 4, 4, 4, 8, 8, 8, 8]


def test_sensor_bias() -> None:
    sensor = ForceSensor(bias_N=(0.5, -0.25, 1.0))
    np.testing.assert_allclose(sensor.sample(0.0, [10.0, 0.0, 0.0]), [10.5, -0.25, 1.0])
    np.testing.assert_array_equal(sensor.bias_N, [0.5, -0.25, 1.0])


def _run(sensor: ForceSensor, n: int = 200) -> np.ndarray:
    f = np.array([10.0, 0.0, 0.0])
    return np.array([sensor.sample(k * 1e-3, f) for k in range(n)])


def test_sensor_noise_reproducible_and_reset() -> None:
    a = _run(ForceSensor(noise_std_N=0.2, seed=7))
    b = _run(ForceSensor(noise_std_N=0.2, seed=7))
    c = _run(ForceSensor(noise_std_N=0.2, seed=8))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    # Noise statistics: zero mean around the true force, the requested standard deviation.
    noise = a - np.array([10.0, 0.0, 0.0])
    assert abs(noise.mean()) < 0.05
    assert noise.std() == pytest.approx(0.2, rel=0.2)
    # reset() restores the generator and the sample clock: the same run again.
    sensor = ForceSensor(noise_std_N=0.2, seed=7)
    first = _run(sensor)
    sensor.reset()
    assert sensor.last_sample_time_s is None
    np.testing.assert_array_equal(_run(sensor), first)
    np.testing.assert_array_equal(first, a)


def test_sensor_noise_with_bias_and_properties() -> None:
    sensor = ForceSensor(rate_Hz=500.0, noise_std_N=0.1, bias_N=(1.0, 2.0, 3.0), seed=3)
    assert sensor.rate_Hz == 500.0
    assert sensor.noise_std_N == 0.1
    assert sensor.seed == 3
    samples = _run(sensor, 2000)
    np.testing.assert_allclose(samples.mean(axis=0), [11.0, 2.0, 3.0], atol=0.02)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"rate_Hz": 0.0}, "rate_Hz must be finite and > 0"),
        ({"rate_Hz": -100.0}, "rate_Hz must be finite and > 0"),
        ({"rate_Hz": math.inf}, "rate_Hz must be finite and > 0"),
        ({"rate_Hz": "fast"}, "rate_Hz must be a number"),
        ({"noise_std_N": -0.1}, "noise_std_N must be finite and >= 0"),
        ({"noise_std_N": math.nan}, "noise_std_N must be finite"),
        ({"bias_N": (0.0, 0.0)}, r"bias_N must have shape \(3,\)"),
        ({"bias_N": (0.0, math.inf, 0.0)}, "bias_N must be finite"),
    ],
)
def test_sensor_validation(kwargs, match) -> None:
    with pytest.raises(ContactError, match=match):
        ForceSensor(**kwargs)


def test_sensor_bad_force_shape() -> None:
    with pytest.raises(ContactError, match=r"force_world must have shape \(3,\)"):
        ForceSensor().sample(0.0, [1.0, 2.0])


# --------------------------------------------------------------------------------------------------
# CameraSensor
# --------------------------------------------------------------------------------------------------


def test_camera_frames_at_the_frame_rate_and_held(two_link: RobotModel) -> None:
    features = paper_features(two_link)  # 50 Hz camera
    sensor = CameraSensor(features)
    assert sensor.period_s == pytest.approx(0.02)
    assert sensor.frame_time_s == -math.inf
    np.testing.assert_array_equal(sensor.features_px, np.zeros(2))
    q_moved = Q_START + 0.1
    taken = [sensor.sample(k * 1e-3, Q_START if k < 20 else q_moved) for k in range(41)]
    assert [k for k, new in enumerate(taken) if new] == [0, 20, 40]
    assert sensor.frame_time_s == pytest.approx(0.04)
    # Noise-free: the frame is the true features at the sampled state, held in between.
    np.testing.assert_array_equal(sensor.features_px, features.features(q_moved))
    sensor.reset()
    assert sensor.sample(0.0, Q_START)
    np.testing.assert_array_equal(sensor.features_px, features.features(Q_START))


def _noisy_frames(sensor: CameraSensor, n: int = 200) -> np.ndarray:
    return np.array([sensor.features_px for k in range(n) if sensor.sample(k * 0.02, Q_START)])


def test_camera_noise_is_seeded_and_reset(two_link: RobotModel) -> None:
    features = paper_features(two_link)
    a = _noisy_frames(CameraSensor(features, pixel_noise_std_px=0.5, seed=3))
    b = _noisy_frames(CameraSensor(features, pixel_noise_std_px=0.5, seed=3))
    c = _noisy_frames(CameraSensor(features, pixel_noise_std_px=0.5, seed=4))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert 0.4 < float(np.std(a - features.features(Q_START))) < 0.6
    sensor = CameraSensor(features, pixel_noise_std_px=0.5, seed=3)
    first = _noisy_frames(sensor)
    sensor.reset()
    np.testing.assert_array_equal(_noisy_frames(sensor), first)
    pixels = np.full(4, 100.0)
    clean = CameraSensor(features).noisy(pixels)
    np.testing.assert_array_equal(clean, pixels)
    assert clean is not pixels


@pytest.mark.parametrize(("noise", "match"), [(-1.0, "must be >= 0"), (math.nan, "finite")])
def test_camera_sensor_validation(two_link: RobotModel, noise: float, match: str) -> None:
    with pytest.raises(CameraError, match=match):
        CameraSensor(paper_features(two_link), pixel_noise_std_px=noise)
