"""The simulated sensors: the force sensor and the camera's frame sampling (Section 5.2).

Both are simulation-side models of real sensors: they sample the plant's true values at their own
rate, hold the last sample in between and add seeded noise, so that the same scenario and seed
give the same measurements bit for bit (:meth:`ForceSensor.reset`, :meth:`CameraSensor.reset`).
The controller sees only these measurements (:class:`vampc.controllers.base.Observation`).

Faults (the scenario's ``faults:`` section, :mod:`vampc.sim.faults`, docs/reliability.md): the
camera can drop frames, deliver them late and lose feature points (occluded, or outside the
image, which any run checks); the force sensor can drop out (no new samples, the last one held
and flagged stale). Without faults the sensors behave, and draw random numbers, exactly as
without the fault machinery.

These run inside the 1 kHz loop: a call between samples only compares times and returns the
held value.
"""

from __future__ import annotations

import math
from collections import deque
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import numpy.typing as npt

from vampc._validation import finite_float, non_negative_float, vector3
from vampc.errors import CameraError, ContactError
from vampc.model.contact import xyz
from vampc.sim.faults import CameraFaults, ForceSensorFaults, FrameDrops

if TYPE_CHECKING:
    from vampc.model.features import PointFeatures

__all__ = ["CameraFrame", "CameraSensor", "ForceSensor"]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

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

    A sample due inside a dropout window of ``faults`` is not taken: the last measurement is
    held and :attr:`stale` is True until the next sample is taken (the first sample, at the
    first call, is always taken).

    Args:
        rate_Hz: Sample rate, Hz (> 0).
        noise_std_N: Standard deviation of the noise on each component, N (>= 0).
        bias_N: Constant bias added to every measurement, world frame, N, shape (3,).
        seed: Seed of the noise generator.
        faults: Dropout windows, or None for none.

    Raises:
        ContactError: On a non-positive or non-finite rate, a negative or non-finite noise, or a
            bias that is not a finite 3-vector.
    """

    __slots__ = (
        "_bias",
        "_bias_xyz",
        "_dropouts",
        "_initial_rng_state",
        "_last",
        "_last_sample_time_s",
        "_next_index",
        "_noise_std",
        "_rate",
        "_rng",
        "_seed",
        "_stale",
    )

    def __init__(
        self,
        rate_Hz: float = 1000.0,
        noise_std_N: float = 0.0,
        bias_N: npt.ArrayLike = (0.0, 0.0, 0.0),
        seed: int | None = 0,
        faults: ForceSensorFaults | None = None,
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
        self._stale = False
        self._dropouts = faults if faults is not None and faults.dropouts else None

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

    @property
    def has_dropouts(self) -> bool:
        """True if dropouts are scheduled."""
        return self._dropouts is not None

    @property
    def stale(self) -> bool:
        """True while the held measurement is older than a sample that was due (a dropout)."""
        return self._stale

    def reset(self) -> None:
        """Forget the held measurement and restore the initial noise generator state."""
        self._rng.bit_generator.state = self._initial_rng_state
        self._last = None
        self._last_sample_time_s = None
        self._next_index = 0
        self._stale = False

    def sample(self, t_s: float, force_world: npt.ArrayLike) -> FloatArray:
        """Read the sensor at time ``t_s``.

        A new measurement is taken if a sample time ``k / rate_Hz`` has been reached since the
        last one (or on the first call after construction or :meth:`reset`); otherwise the last
        measurement is returned unchanged and ``force_world`` is not read.

        Args:
            t_s: Current time, s.
            force_world: True force (on the environment, world frame), N, shape (3,).

        Returns:
            The measured force, world frame, N, shape (3,), read-only (held in a dropout).

        Raises:
            ContactError: If ``force_world`` does not have shape (3,) when a sample is taken.
        """
        index = math.floor(t_s * self._rate + _SAMPLE_EPS)
        last = self._last
        if last is not None and index < self._next_index:
            return last
        dropouts = self._dropouts
        if dropouts is not None and last is not None and dropouts.dropped(index / self._rate):
            self._next_index = index + 1
            self._stale = True
            return last
        self._stale = False
        fx, fy, fz = xyz(force_world, "force_world")
        bx, by, bz = self._bias_xyz
        if self._noise_std > 0.0:
            nx, ny, nz = self._rng.normal(0.0, self._noise_std, 3).tolist()
            m = np.array((fx + bx + nx, fy + by + ny, fz + bz + nz))
        else:
            m = np.array((fx + bx, fy + by, fz + bz))
        m.setflags(write=False)  # (cheaper than m.flags.writeable = False)
        self._last = m
        self._next_index = index + 1
        self._last_sample_time_s = index / self._rate
        return m


class CameraFrame(NamedTuple):
    """One camera frame taken and waiting for its delivery (latency).

    Attributes:
        time_s: Capture time, s.
        pixels_px: Measured pixels (noise included), px, shape (2k,).
        valid: Which points were seen (not occluded, inside the image), shape (k,).
        q: The plant's joint positions at the capture, rad, shape (n,).
    """

    time_s: float
    pixels_px: FloatArray
    valid: BoolArray
    q: FloatArray


class CameraSensor:
    """A simulated camera: images at the camera's frame rate, held between frames, pixel noise.

    Frames are taken at the times ``k / frame_rate_Hz`` (k = 0, 1, 2, ...) of
    ``features.camera``. A frame measures the true features ``features.features(q)`` (Eq. 2)
    plus seeded Gaussian noise ``N(0, pixel_noise_std_px^2)`` on every pixel value, drawn from
    the sensor's own ``numpy.random.default_rng(seed)``; without noise the generator is never
    advanced. :meth:`reset` restores the initial state.

    A point whose true projection falls outside the image ``[0, width] x [0, height]`` is not
    seen: :attr:`features_valid` marks it False and its pixels hold their last seen values.
    With ``faults`` (:class:`~vampc.sim.faults.CameraFaults`):

    - a frame (other than the first, at t = 0) is dropped with ``drop_probability`` (one draw
      per frame from ``default_rng(drop_seed)``) or inside a drop window: it never arrives;
    - frames other than the first arrive ``latency_s`` after their capture: the held frame is
      then the last one *delivered*, with its capture time (:attr:`frame_time_s`) and the joint
      positions of its capture (:attr:`frame_q`);
    - an occluded point is not seen, as a point outside the image.

    Args:
        features: The plant's feature model (its camera gives the frame rate and image size).
        pixel_noise_std_px: Standard deviation of the pixel noise, px (>= 0).
        seed: Seed of the noise generator.
        faults: The camera's fault schedule, or None for none.
        drop_seed: Seed of the frame-drop generator (default ``seed + 2``).

    Attributes:
        features: The feature model.
        pixel_noise_std_px: The noise standard deviation, px.
        seed: The seed.
        faults: The fault schedule.
        features_px: Pixels of the last delivered frame (held), px, shape (2k,) (zeros before the
            first frame); replaced, never modified, by a new frame.
        features_valid: Which points that frame saw, shape (k,) (replaced, never modified).
        all_valid: True if that frame saw every point.
        frame_time_s: Capture time of that frame, s (-inf before the first one).
        frame_q: Joint positions at that capture, rad, shape (n,), or None before the first one.
        frames_taken: Frames taken since the reset.
        frames_dropped: Frames dropped since the reset.

    Raises:
        CameraError: If the noise is negative or not a finite number.
    """

    def __init__(
        self,
        features: PointFeatures,
        *,
        pixel_noise_std_px: float = 0.0,
        seed: int = 0,
        faults: CameraFaults | None = None,
        drop_seed: int | None = None,
    ) -> None:
        sigma = finite_float(pixel_noise_std_px, "pixel_noise_std_px", CameraError)
        if sigma < 0.0:
            raise CameraError(f"CameraSensor: pixel_noise_std_px must be >= 0, got {sigma!r}")
        self.features = features
        self.pixel_noise_std_px = sigma
        self.seed = seed
        self.faults = faults if faults is not None else CameraFaults()
        for occlusion in self.faults.occlusions:
            if not 0 <= occlusion.point < features.n_points:
                raise CameraError(
                    f"CameraSensor: occluded point {occlusion.point} does not exist "
                    f"({features.n_points} points)"
                )
        self._faulty = self.faults.active
        self._drops = FrameDrops(self.faults, seed + 2 if drop_seed is None else drop_seed)
        intrinsics = features.camera.intrinsics
        self._width_px = float(intrinsics.width_px)
        self._height_px = float(intrinsics.height_px)
        self._period_s = 1.0 / features.camera.frame_rate_Hz
        self._rng = np.random.default_rng(seed)
        self._initial_rng_state = self._rng.bit_generator.state
        self.reset()

    @property
    def period_s(self) -> float:
        """Time between two frames, s."""
        return self._period_s

    def reset(self) -> None:
        """Forget the held frame and restore the initial noise and drop generator states."""
        self._rng.bit_generator.state = self._initial_rng_state
        self._drops.reset()
        self._next_index = 0
        self._pending: deque[tuple[float, CameraFrame]] = deque()  # (arrival time, frame)
        self.frame_time_s = -math.inf
        self.features_px: FloatArray = np.zeros(self.features.dim)
        self.features_valid: BoolArray = np.ones(self.features.n_points, dtype=bool)
        self.all_valid = True
        self.frame_q: FloatArray | None = None
        self.frames_taken = 0
        self.frames_dropped = 0

    def noisy(self, pixels: npt.ArrayLike) -> FloatArray:
        """``pixels`` plus the sensor's seeded noise (a new array; no noise: a plain copy).

        Args:
            pixels: Any array of pixel values (e.g. a stacked (2k,) vector), px.
        """
        values = np.array(pixels, dtype=float)
        if self.pixel_noise_std_px == 0.0:
            return values
        return values + self._rng.normal(0.0, self.pixel_noise_std_px, size=values.shape)

    def in_image(self, pixels: FloatArray) -> BoolArray:
        """Which points of a stacked (2k,) pixel vector lie in ``[0, width] x [0, height]``."""
        u, v = pixels[0::2], pixels[1::2]
        return (u >= 0.0) & (u <= self._width_px) & (v >= 0.0) & (v <= self._height_px)

    def sample(self, t_s: float, q: FloatArray) -> bool:
        """Take a frame at ``t_s`` if one is due, deliver the frames that have arrived.

        Args:
            t_s: Current time, s (non-decreasing between resets).
            q: The plant's true joint positions, rad, shape (n,) (read only for a frame).

        Returns:
            True if a new frame was delivered (then :attr:`features_px`,
            :attr:`features_valid`, :attr:`frame_time_s` and :attr:`frame_q` changed).

        Raises:
            CameraError: If a point is at or behind the camera when a frame is taken.
        """
        due = t_s + _FRAME_TIME_EPS_S >= self._next_index * self._period_s
        if not self._faulty:
            if not due:
                return False
            s_true = self.features.features(q)
            pixels = self.noisy(s_true) if self.pixel_noise_std_px > 0 else s_true
            self._next_index += 1
            self.frames_taken += 1
            self._deliver(CameraFrame(t_s, pixels, self.in_image(s_true), q.copy()))
            return True
        if due:
            self._take(t_s, q)
        delivered = False
        pending = self._pending
        while pending and pending[0][0] <= t_s + _FRAME_TIME_EPS_S:
            self._deliver(pending.popleft()[1])
            delivered = True
        return delivered

    def _take(self, t_s: float, q: FloatArray) -> None:
        """Take the frame due at ``t_s``: drop it or queue it for its delivery time."""
        first = self._next_index == 0
        self._next_index += 1
        self.frames_taken += 1
        s_true = self.features.features(q)
        pixels = self.noisy(s_true) if self.pixel_noise_std_px > 0 else s_true
        if not first and self._drops.dropped(t_s):
            self.frames_dropped += 1
            return
        valid = self.in_image(s_true) & self.faults.visible(t_s, self.features.n_points)
        arrival_s = t_s if first else t_s + self.faults.latency_s
        self._pending.append((arrival_s, CameraFrame(t_s, pixels, valid, q.copy())))

    def _deliver(self, frame: CameraFrame) -> None:
        """Make ``frame`` the held one; unseen points keep their last pixels."""
        if frame.valid.all():  # 50 Hz: the extra reduction is cheap
            self.features_px = frame.pixels_px
        else:
            seen = np.repeat(frame.valid, 2)
            held = self.features_px.copy()
            held[seen] = frame.pixels_px[seen]
            self.features_px = held
        self.features_valid = frame.valid
        self.all_valid = bool(frame.valid.all())
        self.frame_time_s = frame.time_s
        self.frame_q = frame.q
