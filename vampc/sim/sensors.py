"""The simulated sensors: the force sensor and the camera's frame sampling (Section 5.2).

Both are simulation-side models of real sensors: they sample the plant's true values at their own
rate, hold the last sample in between and add seeded noise, so that the same scenario and seed
give the same measurements bit for bit (:meth:`ForceSensor.reset`, :meth:`CameraSensor.reset`).
The controller sees only these measurements (:class:`vampc.controllers.base.Observation`).

These run inside the 1 kHz loop: a call between samples only compares times and returns the
held value.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from vampc._validation import finite_float, non_negative_float, vector3
from vampc.errors import CameraError, ContactError
from vampc.model.contact import xyz

if TYPE_CHECKING:
    from vampc.model.features import PointFeatures

__all__ = ["CameraSensor", "ForceSensor"]

FloatArray = npt.NDArray[np.float64]

# Tolerance, in samples, used when deciding whether a sensor sample is due at ``t_s``: a time that
# is a float-rounded multiple of the sample period (k * dt accumulated, k / rate, ...) still counts.
_SAMPLE_EPS = 1e-6
# Tolerance, in s, of the camera's frame times (a frame is due when t + 1e-9 >= k / rate).
_FRAME_TIME_EPS_S = 1e-9


class ForceSensor:
    """A sampled force sensor with constant bias and seeded Gaussian noise.

    Samples are taken at the times ``k / rate_Hz`` (k = 0, 1, 2, ...). Between samples the last
    measurement is held. A measurement is ``force_world + bias_N + N(0, noise_std_N^2 I)``, the
    noise drawn from the sensor's own ``numpy.random.default_rng(seed)``; :meth:`reset` restores
    the initial state so that runs are reproducible.

    The returned array is read-only and is the same object while held; copy it to modify it.
    Times are expected to be non-decreasing between resets (a time before the last sample just
    holds the last measurement).

    Args:
        rate_Hz: Sample rate, Hz (> 0).
        noise_std_N: Standard deviation of the noise on each component, N (>= 0).
        bias_N: Constant bias added to every measurement, world frame, N, shape (3,).
        seed: Seed of the noise generator.

    Raises:
        ContactError: On a non-positive or non-finite rate, a negative or non-finite noise, or a
            bias that is not a finite 3-vector.
    """

    __slots__ = (
        "_bias",
        "_bias_xyz",
        "_initial_rng_state",
        "_last",
        "_last_sample_time_s",
        "_next_index",
        "_noise_std",
        "_rate",
        "_rng",
        "_seed",
    )

    def __init__(
        self,
        rate_Hz: float = 1000.0,
        noise_std_N: float = 0.0,
        bias_N: npt.ArrayLike = (0.0, 0.0, 0.0),
        seed: int | None = 0,
    ) -> None:
        try:
            rate = float(rate_Hz)
        except (TypeError, ValueError) as e:
            raise ContactError(f"ForceSensor rate_Hz must be a number, got {rate_Hz!r}") from e
        if not math.isfinite(rate) or rate <= 0.0:
            raise ContactError(f"ForceSensor rate_Hz must be finite and > 0, got {rate_Hz!r}")
        self._rate = rate
        self._noise_std = non_negative_float(noise_std_N, "ForceSensor noise_std_N", ContactError)
        self._bias = vector3(bias_N, "ForceSensor bias_N", ContactError)
        self._bias_xyz = tuple(self._bias.tolist())
        self._seed = seed
        self._rng = np.random.default_rng(seed)
        self._initial_rng_state = self._rng.bit_generator.state
        self._last: FloatArray | None = None
        self._last_sample_time_s: float | None = None
        self._next_index = 0

    @property
    def rate_Hz(self) -> float:
        """Sample rate, Hz."""
        return self._rate

    @property
    def noise_std_N(self) -> float:
        """Standard deviation of the noise on each component, N."""
        return self._noise_std

    @property
    def bias_N(self) -> FloatArray:
        """Constant measurement bias, world frame, N, shape (3,), read-only."""
        return self._bias

    @property
    def seed(self) -> int | None:
        """Seed of the noise generator."""
        return self._seed

    @property
    def last_sample_time_s(self) -> float | None:
        """Time of the last sample, s (``k / rate_Hz``), or None before the first sample."""
        return self._last_sample_time_s

    def reset(self) -> None:
        """Forget the held measurement and restore the initial noise generator state."""
        self._rng.bit_generator.state = self._initial_rng_state
        self._last = None
        self._last_sample_time_s = None
        self._next_index = 0

    def sample(self, t_s: float, force_world: npt.ArrayLike) -> FloatArray:
        """Read the sensor at time ``t_s``.

        A new measurement is taken if a sample time ``k / rate_Hz`` has been reached since the
        last one (or on the first call after construction or :meth:`reset`); otherwise the last
        measurement is returned unchanged and ``force_world`` is not read.

        Args:
            t_s: Current time, s.
            force_world: True force (on the environment, world frame), N, shape (3,).

        Returns:
            The measured force, world frame, N, shape (3,), read-only.

        Raises:
            ContactError: If ``force_world`` does not have shape (3,) when a sample is taken.
        """
        index = math.floor(t_s * self._rate + _SAMPLE_EPS)
        last = self._last
        if last is not None and index < self._next_index:
            return last
        fx, fy, fz = xyz(force_world, "force_world")
        bx, by, bz = self._bias_xyz
        if self._noise_std > 0.0:
            nx, ny, nz = self._rng.normal(0.0, self._noise_std, 3).tolist()
            m = np.array((fx + bx + nx, fy + by + ny, fz + bz + nz))
        else:
            m = np.array((fx + bx, fy + by, fz + bz))
        m.flags.writeable = False
        self._last = m
        self._next_index = index + 1
        self._last_sample_time_s = index / self._rate
        return m


class CameraSensor:
    """A simulated camera: images at the camera's frame rate, held between frames, pixel noise.

    Frames are taken at the times ``k / frame_rate_Hz`` (k = 0, 1, 2, ...) of
    ``features.camera``. A frame measures the true features ``features.features(q)`` (Eq. 2)
    plus seeded Gaussian noise ``N(0, pixel_noise_std_px^2)`` on every pixel value, drawn from
    the sensor's own ``numpy.random.default_rng(seed)``; without noise the generator is never
    advanced. :meth:`reset` restores the initial state.

    Args:
        features: The plant's feature model (its camera gives the frame rate).
        pixel_noise_std_px: Standard deviation of the pixel noise, px (>= 0).
        seed: Seed of the noise generator.

    Attributes:
        features: The feature model.
        pixel_noise_std_px: The noise standard deviation, px.
        seed: The seed.
        features_px: Pixels of the last frame (held), px, shape (2k,) (zeros before the first
            frame); replaced, never modified, by a new frame.
        frame_time_s: Time of the last frame, s (-inf before the first one).

    Raises:
        CameraError: If the noise is negative or not a finite number.
    """

    def __init__(
        self, features: PointFeatures, *, pixel_noise_std_px: float = 0.0, seed: int = 0
    ) -> None:
        sigma = finite_float(pixel_noise_std_px, "pixel_noise_std_px", CameraError)
        if sigma < 0.0:
            raise CameraError(f"CameraSensor: pixel_noise_std_px must be >= 0, got {sigma!r}")
        self.features = features
        self.pixel_noise_std_px = sigma
        self.seed = seed
        self._period_s = 1.0 / features.camera.frame_rate_Hz
        self._rng = np.random.default_rng(seed)
        self._initial_rng_state = self._rng.bit_generator.state
        self.reset()

    @property
    def period_s(self) -> float:
        """Time between two frames, s."""
        return self._period_s

    def reset(self) -> None:
        """Forget the held frame and restore the initial noise generator state."""
        self._rng.bit_generator.state = self._initial_rng_state
        self._next_index = 0
        self.frame_time_s = -math.inf
        self.features_px: FloatArray = np.zeros(self.features.dim)

    def noisy(self, pixels: npt.ArrayLike) -> FloatArray:
        """``pixels`` plus the sensor's seeded noise (a new array; no noise: a plain copy).

        Args:
            pixels: Any array of pixel values (e.g. a stacked (2k,) vector), px.
        """
        values = np.array(pixels, dtype=float)
        if self.pixel_noise_std_px == 0.0:
            return values
        return values + self._rng.normal(0.0, self.pixel_noise_std_px, size=values.shape)

    def sample(self, t_s: float, q: FloatArray) -> bool:
        """Take a frame at ``t_s`` if one is due; otherwise keep the held one.

        Args:
            t_s: Current time, s (non-decreasing between resets).
            q: The plant's true joint positions, rad, shape (n,) (read only for a frame).

        Returns:
            True if a new frame was taken (then :attr:`features_px` and :attr:`frame_time_s`
            changed).

        Raises:
            CameraError: If a point is at or behind the camera when a frame is taken.
        """
        if t_s + _FRAME_TIME_EPS_S < self._next_index * self._period_s:
            return False
        s_true = self.features.features(q)
        self.features_px = self.noisy(s_true) if self.pixel_noise_std_px > 0 else s_true
        self.frame_time_s = t_s
        self._next_index += 1
        return True
