"""Force estimation: the measured force made fit for control, and the wall estimated online.

Beyond the paper, which feeds the raw force to the admittance, the predictor and the torque
generator and knows the wall exactly (its Section 6 names an observer of the environment as
ongoing work). :class:`ForceEstimator` turns the raw samples of a force sensor (the force the
tool exerts on the environment, world frame, N) into a :class:`ForceEstimate`, one update per
sample (1 kHz), in this order (docs/force_estimation.md has the equations and the reasons):

1. **Low-pass filter** of the three force components::

       y_k = a y_{k-1} + (1 - a) f_k,     a = exp(-2 pi f_c dt)

   the exact solution of ``tau_f y' = f - y`` (``tau_f = 1 / (2 pi f_c)``) with the sample
   ``f_k`` held over the interval ``(t_{k-1}, t_k]`` it ends (no extra sample of delay). The
   first valid sample initialises ``y``.
2. **Tare** ``b``: while the tool is *certainly in free space* (farther from the estimated plane
   than ``free_space_clearance_m``), the mean of the raw samples with gain
   ``max(1/n, 1 - exp(-dt / T_b))`` (a running mean, then an exponential average); frozen
   otherwise. The spread of the raw normal force about it is the noise the estimator weighs
   its samples with. Without a plane along d: whenever not in contact.
3. **Contact** with hysteresis on ``F_n = d . (y - b)`` *and* the estimated distance: on when
   ``F_n > contact_on_N`` and the tool is not certainly in free space; off when
   ``F_n < contact_off_N`` or the tool is certainly in free space.
4. **Wall estimate**: stiffness ``k`` and plane offset ``delta`` (along the plane's normal,
   > 0 towards free space) by exponentially weighted least squares with a prior
   ``(k_0, 0)``, on the filtered force in contact::

       F_n = k s (x + delta)  filtered  =  theta_1 phi_1 + theta_2 phi_2
       x = n . (c - p)   (the model's penetration),   s = [x + delta_hat > 0]
       phi_1 = filter(s x),   phi_2 = filter(s),   theta = (k, k delta)

   ``k`` clamped to ``[k_0 / r, k_0 r]`` and used once its posterior standard deviation is
   small; out of contact the ratchet ``delta <= -x`` (no contact felt: the wall is at least as
   deep as the tool), at contact onset ``x + delta >= F_n / k`` (contact felt: the tool is in).

Every update is plain float arithmetic on 3-vectors (no Pinocchio, no linear algebra library);
it allocates the read-only arrays of the returned estimate (about 5 us on a 2-core machine,
``benchmarks/force_estimation.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from pydantic import ValidationInfo, field_validator

from vampc.controllers.base import FloatArray
from vampc.errors import ControllerError
from vampc.model.contact import ContactPlane, Environment, find_contact_plane, xyz
from vampc.params import Bool, NonNegativeNum, PositiveNum, params_dataclass

__all__ = ["ForceEstimate", "ForceEstimationParams", "ForceEstimator"]


@params_dataclass
class ForceEstimationParams:
    """Parameters of the force filter, tare, contact detection and wall estimation.

    Checked on construction (:class:`~vampc.errors.ConfigError` naming the key). Defaults suit a
    six-axis force/torque sensor at 1 kHz (noise up to 0.3 N, bias up to a few tenths of a N) and
    the paper's wall (10000 N/m); docs/force_estimation.md gives the reasons.

    Attributes:
        filter_cutoff_Hz: Cut-off f_c of the first-order low-pass on the three force components
            (and the estimator's regressors), Hz, > 0; None: no filter. Default 15: time
            constant 10.6 ms, 0.3 N of white noise at 1 kHz becomes 0.065 N.
        contact_on_N: Filtered, tared normal force above which contact begins, N, > 0.
        contact_off_N: Filtered, tared normal force below which contact ends, N, >= 0 and below
            ``contact_on_N``.
        contact_on_noise_sigmas: The thresholds grow with the sensor: contact begins above
            ``max(contact_on_N, n sigma_f)`` with ``sigma_f`` the filtered noise's standard
            deviation (from the raw noise measured in free space and the filter's pole ``a``,
            ``sigma_f = sigma sqrt((1 - a) / (1 + a))``) and ends below the same threshold
            scaled by ``contact_off_N / contact_on_N``; n > 0, default 6 (a false contact, which
            also moves the estimated wall to the tool, about once in 10^9 samples).
        free_space_clearance_m: Distance to the estimated plane above which the tool is certainly
            in free space (tare allowed, contact impossible), m, > 0. A wall that is really more
            than this closer than the model is not recognised as the wall.
        tare_time_constant_s: Time constant T_b of the exponential average of the raw samples
            that is the tare, s, > 0 (after a running mean of the first T_b / dt samples).
        tare_max_force_N: Magnitude of the filtered, tared force above which a free-space sample
            is not used for the tare (a collision with something the model does not know is no
            bias), N, > 0; None: no limit. The first tare sample is always used.
        stiffness_estimation: Estimate the stiffness and the plane offset online (else: the prior
            stiffness and the model's plane).
        estimator_forgetting_time_s: Forgetting time T of the least squares, s, > 0: a sample
            of age t weighs ``exp(-t / T)`` (the prior keeps its weight), also across the time
            out of contact.
        stiffness_bounds_ratio: r, >= 1: the estimate is clamped to ``[k_0 / r, k_0 r]``.
        stiffness_max_relative_std: The least-squares stiffness is used once its posterior
            standard deviation is at most this fraction of it (dimensionless, > 0); until then
            the last one used (the prior at first) is kept, with the plane offset that gives the
            fitted force at the current position. A slow first contact gives a slope from a few
            hundredths of a millimetre: used at once, it swings by tens of per cent.
        prior_stiffness_std_ratio: Prior standard deviation of the stiffness, relative to the
            prior k_0, > 0.
        prior_plane_offset_std_m: Prior standard deviation of the plane offset, m, > 0.
        estimator_force_std_N: Least standard deviation of the force noise assumed by the
            estimator, N, > 0. The noise is measured in free space (the spread of the raw normal
            force about the tare); this floor covers the model's own error and a start without
            free space. The *raw* noise is the right weight of a *filtered* sample: filtering
            correlates the samples and adds no information.
        estimator_settle_time_s: Time the tool must have been inside the estimated wall (and
            in contact) before its samples enter the estimator, s, >= 0: for a few filter time
            constants after the tool crosses the wall the filtered force still holds the other
            side of the kink of the unilateral contact, which the filtered regressors model only
            as well as the wall is known. Default 0.03 (3 filter time constants at 15 Hz).
    """

    filter_cutoff_Hz: PositiveNum | None = 15.0
    contact_on_N: PositiveNum = 0.3
    contact_off_N: NonNegativeNum = 0.15
    contact_on_noise_sigmas: PositiveNum = 6.0
    free_space_clearance_m: PositiveNum = 0.02
    tare_time_constant_s: PositiveNum = 0.2
    tare_max_force_N: PositiveNum | None = 1.0
    stiffness_estimation: Bool = True
    estimator_forgetting_time_s: PositiveNum = 1.0
    stiffness_bounds_ratio: PositiveNum = 10.0
    stiffness_max_relative_std: PositiveNum = 0.05
    prior_stiffness_std_ratio: PositiveNum = 1.0
    prior_plane_offset_std_m: PositiveNum = 0.005
    estimator_force_std_N: PositiveNum = 0.02
    estimator_settle_time_s: NonNegativeNum = 0.03

    @field_validator("contact_off_N")
    @classmethod
    def _off_below_on(cls, value: float, info: ValidationInfo) -> float:
        on = info.data.get("contact_on_N")
        if on is not None and not value < on:
            raise ValueError(f"must be below contact_on_N ({on}) for the hysteresis, got {value}")
        return value

    @field_validator("stiffness_bounds_ratio")
    @classmethod
    def _ratio_at_least_one(cls, value: float) -> float:
        if value < 1.0:
            raise ValueError(f"must be >= 1 (the bounds are k_0 / r and k_0 r), got {value}")
        return value


@dataclass(frozen=True, slots=True)
class ForceEstimate:
    """What the controller should use of the force sensor at one sample.

    Attributes:
        force_world_N: Filtered, tared force the tool exerts on the environment, world frame, N,
            shape (3,), read-only.
        normal_force_N: Its component along the force direction d, N.
        in_contact: Contact decided with hysteresis on ``normal_force_N`` and the distance.
        bias_world_N: The tare (estimated sensor bias), world frame, N, shape (3,), read-only.
        stiffness_N_per_m: Current stiffness estimate, N/m (the prior until the contact data
            determine it; NaN without a contact model and without a prior).
        plane_offset_m: Estimated shift of the contact plane along its normal (towards free
            space) from the model's plane, m (0: the model's plane).
        penetration_m: Penetration of the current tool position into the estimated plane along
            its normal, m (> 0 inside, minus the distance in free space); ``-inf`` without a
            contact model. Geometric, from the raw position (no filter lag); ``normal_force_N /
            stiffness_N_per_m`` is the force-based reading in contact.
        has_contact_model: True if a plane of the environment lies along d.
        stiffness_std_N_per_m: Posterior standard deviation of the least-squares stiffness, N/m
            (``inf`` without a contact model; the prior's before contact data).
        noise_std_N: Standard deviation of the raw normal force noise measured in free space, N
            (0 before any free-space sample).
    """

    force_world_N: FloatArray
    normal_force_N: float
    in_contact: bool
    bias_world_N: FloatArray
    stiffness_N_per_m: float
    plane_offset_m: float
    penetration_m: float
    has_contact_model: bool = False
    stiffness_std_N_per_m: float = math.inf
    noise_std_N: float = 0.0


def _check_positive(name: str, value: object) -> None:
    """Raise ControllerError unless ``value`` is a finite number > 0 (never a bool)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ControllerError(f"ForceEstimator {name} must be a number > 0, got {value!r}")
    if not (math.isfinite(value) and value > 0.0):
        raise ControllerError(f"ForceEstimator {name} must be finite and > 0, got {value!r}")


def _read_only(x: float, y: float, z: float) -> FloatArray:
    a = np.array((x, y, z))
    a.setflags(write=False)
    return a


class ForceEstimator:
    """Filter, tare, contact detection and online wall estimation of a force sensor.

    Call :meth:`update` at every sample (the controller's 1 kHz step). Not thread-safe.

    Args:
        environment: The controller's environment model; the plane along the force direction
            (:func:`~vampc.model.contact.find_contact_plane`) is the contact model.
        params: The parameters.
        prior_stiffness_N_per_m: Prior stiffness k_0, N/m (> 0), e.g. the MPC's K_fm; None: the
            stiffness of the plane along d.
        rate_Hz: Nominal sample rate, Hz (> 0): the filter coefficients are computed for it
            once, and again only for an update with another ``dt_s``.

    Raises:
        ControllerError: If ``rate_Hz`` or ``prior_stiffness_N_per_m`` is not a finite number
            > 0, ``params`` is not a :class:`ForceEstimationParams` or ``environment`` not an
            :class:`~vampc.model.contact.Environment`.
    """

    def __init__(
        self,
        environment: Environment,
        params: ForceEstimationParams,
        *,
        prior_stiffness_N_per_m: float | None = None,
        rate_Hz: float,
    ) -> None:
        if not isinstance(params, ForceEstimationParams):
            raise ControllerError(
                f"ForceEstimator params must be ForceEstimationParams, got {type(params).__name__}"
            )
        if not isinstance(environment, Environment):
            raise ControllerError(
                f"ForceEstimator environment must be an Environment, got "
                f"{type(environment).__name__}"
            )
        _check_positive("rate_Hz", rate_Hz)
        if prior_stiffness_N_per_m is not None:
            _check_positive("prior_stiffness_N_per_m", prior_stiffness_N_per_m)
        self.environment = environment
        self.params = params
        self.prior_stiffness_N_per_m = (
            None if prior_stiffness_N_per_m is None else float(prior_stiffness_N_per_m)
        )
        self.rate_Hz = float(rate_Hz)
        self._dt_s = -1.0
        self._set_coefficients(1.0 / self.rate_Hz)
        self.reset()

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Forget everything: no filter state, no tare, no contact, the prior wall."""
        self._initialised = False
        self._fx = self._fy = self._fz = 0.0  # filtered force, N
        self._bx = self._by = self._bz = 0.0  # tare, N
        self._noise_var = 0.0  # raw normal-force noise variance in free space, N^2
        self._tare_samples = 0
        self._bias_array = _read_only(0.0, 0.0, 0.0)
        self._in_contact = False
        self._direction: tuple[float, ...] | None = None
        self._unit = (0.0, 0.0, 0.0)
        self._plane: ContactPlane | None = None
        self._wall_plane: ContactPlane | None = None  # the plane the wall estimate is of
        self._plane_coeffs = (0.0, 0.0, 0.0, 0.0)  # n, n . point
        self._reset_wall()
        self._estimate = ForceEstimate(
            force_world_N=_read_only(0.0, 0.0, 0.0),
            normal_force_N=0.0,
            in_contact=False,
            bias_world_N=self._bias_array,
            stiffness_N_per_m=self._k0,
            plane_offset_m=0.0,
            penetration_m=-math.inf,
        )

    def _reset_wall(self) -> None:
        """The prior of the wall estimate (k_0, delta = 0) and its information matrix."""
        plane = self._plane
        if self.prior_stiffness_N_per_m is not None:
            k0 = self.prior_stiffness_N_per_m
        elif plane is None:
            k0 = math.nan  # no contact model and no prior: no stiffness to report
        elif plane.stiffness_N_per_m > 0.0:
            k0 = plane.stiffness_N_per_m
        else:
            raise ControllerError(
                "ForceEstimator: the plane along the force direction has stiffness 0; give "
                "prior_stiffness_N_per_m"
            )
        p = self.params
        self._k0 = k0
        self._k_min = k0 / p.stiffness_bounds_ratio
        self._k_max = k0 * p.stiffness_bounds_ratio
        # Least-squares state theta = (k, k delta) and information R (inverse covariance).
        self._theta1, self._theta2 = k0, 0.0
        self._prior11 = 1.0 / (p.prior_stiffness_std_ratio * k0) ** 2
        self._prior22 = 1.0 / (k0 * p.prior_plane_offset_std_m) ** 2
        self._r11, self._r12, self._r22 = self._prior11, 0.0, self._prior22
        self._data_age_s = 0.0  # time since the last least-squares sample, s
        # What is reported (and used for the distance): the stiffness last trusted, its offset.
        self._k = k0
        self._delta = 0.0
        # Regressors of the filtered force: the force filter on s x and on s, s = [x + delta > 0].
        self._phi1 = self._phi2 = 0.0
        self._phi_initialised = False
        self._inside_time_s = 0.0  # time s has been 1 (the tool inside the estimated wall)

    def _set_coefficients(self, dt_s: float) -> None:
        p = self.params
        self._dt_s = dt_s
        fc = p.filter_cutoff_Hz
        self._alpha = 0.0 if fc is None else math.exp(-2.0 * math.pi * fc * dt_s)
        self._tare_gain = 1.0 - math.exp(-dt_s / p.tare_time_constant_s)
        self._lambda = math.exp(-dt_s / p.estimator_forgetting_time_s)

    def _set_direction(self, direction: tuple[float, ...]) -> None:
        """A new force direction: its unit vector and plane (another plane restarts the wall)."""
        self._direction = direction
        dx, dy, dz = direction
        norm = math.sqrt(dx * dx + dy * dy + dz * dz)
        if not math.isfinite(norm):
            raise ControllerError(
                f"ForceEstimator: direction_world must be finite, got {direction}"
            )
        if norm > 1e-12:
            self._unit = (dx / norm, dy / norm, dz / norm)
            plane = find_contact_plane(self.environment, self._unit)
        else:
            self._unit = (0.0, 0.0, 0.0)
            plane = None
        if plane is not self._plane:
            self._plane = plane
            self._in_contact = False
            if plane is not None and plane is not self._wall_plane:
                # Another wall: its own prior (no plane for a while keeps the last wall's).
                self._wall_plane = plane
                nx, ny, nz, offset, _, _ = plane._coeffs
                self._plane_coeffs = (nx, ny, nz, offset)
                self._reset_wall()

    @property
    def estimate(self) -> ForceEstimate:
        """The estimate of the last update (the initial one before any valid sample)."""
        return self._estimate

    @property
    def plane(self) -> ContactPlane | None:
        """The model's plane along the last force direction (None: no contact model)."""
        return self._plane

    def penetration_at_m(self, position_world: npt.ArrayLike) -> float:
        """Penetration of a tool position into the estimated plane, m (-inf without a plane).

        Args:
            position_world: Tool position, world frame, m, shape (3,).

        Returns:
            ``n . (c - p) + delta``: > 0 inside, minus the distance in free space.

        Raises:
            ContactError: If ``position_world`` does not have shape (3,).
        """
        if self._plane is None:
            return -math.inf
        x, y, z = xyz(position_world, "position_world")
        nx, ny, nz, offset = self._plane_coeffs
        return offset - (nx * x + ny * y + nz * z) + self._delta

    # ----------------------------------------------------------------- update

    def update(
        self,
        force_world_N: npt.ArrayLike,
        force_valid: bool,
        position_world: npt.ArrayLike,
        direction_world: npt.ArrayLike,
        dt_s: float,
    ) -> ForceEstimate:
        """Process one force sample.

        Args:
            force_world_N: Raw measured force the tool exerts on the environment, world frame,
                N, shape (3,).
            force_valid: False during a sensor dropout: everything is held and the last estimate
                is returned.
            position_world: Tool position the controller's model computes from the measured
                joints, world frame, m, shape (3,).
            direction_world: Force command direction d, world frame, shape (3,) (normalised
                here; zero: no contact model).
            dt_s: Time since the previous sample, s (> 0).

        Returns:
            The new estimate (also :attr:`estimate`).

        Raises:
            ControllerError: If ``dt_s`` is not a finite number > 0, ``force_world_N`` (of a
                valid sample) or ``direction_world`` is not finite, or the plane along it has
                stiffness 0 and there is no prior.
            ContactError: If a vector does not have shape (3,).
        """
        if not force_valid:
            return self._estimate
        if dt_s != self._dt_s:
            if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0.0):
                raise ControllerError(f"ForceEstimator.update: dt_s must be > 0, got {dt_s!r}")
            self._set_coefficients(float(dt_s))
        p = self.params
        rx, ry, rz = xyz(force_world_N, "force_world_N")
        if not (math.isfinite(rx) and math.isfinite(ry) and math.isfinite(rz)):
            # One non-finite sample would poison the filter and the tare for good.
            raise ControllerError(
                f"ForceEstimator.update: force_world_N must be finite, got ({rx}, {ry}, {rz}); "
                "mark a bad sample with force_valid=False (it is then held)"
            )
        qx, qy, qz = xyz(position_world, "position_world")
        direction = tuple(xyz(direction_world, "direction_world"))
        if direction != self._direction:
            self._set_direction(direction)
        dx, dy, dz = self._unit

        # 1. Low-pass filter of the force (the first valid sample initialises it).
        if not self._initialised or self._alpha == 0.0:  # first sample, or no filter
            self._fx, self._fy, self._fz = rx, ry, rz
            self._initialised = True
        else:
            g = 1.0 - self._alpha
            self._fx += g * (rx - self._fx)
            self._fy += g * (ry - self._fy)
            self._fz += g * (rz - self._fz)

        plane = self._plane
        if plane is not None:
            nx, ny, nz, offset = self._plane_coeffs
            model_penetration = offset - (nx * qx + ny * qy + nz * qz)
            penetration = model_penetration + self._delta
            certainly_free = -penetration > p.free_space_clearance_m
            # The regressors (s x, s) through the force filter: the estimated wall's own kink.
            inside = 1.0 if penetration > 0.0 else 0.0
            self._inside_time_s = self._inside_time_s + dt_s if inside else 0.0
            self._data_age_s += dt_s
            if self._phi_initialised and self._alpha != 0.0:
                g = 1.0 - self._alpha
                self._phi1 += g * (inside * model_penetration - self._phi1)
                self._phi2 += g * (inside - self._phi2)
            else:
                self._phi1, self._phi2 = inside * model_penetration, inside
                self._phi_initialised = True
        else:
            model_penetration = penetration = -math.inf
            certainly_free = not self._in_contact

        # 2. Tare: average of the raw samples while certainly in free space; the spread of the
        # raw normal force about it is the noise the estimator weighs its samples with.
        if certainly_free:
            n = self._tare_samples
            accept = n == 0
            if not accept:
                limit = p.tare_max_force_N
                if limit is None:
                    accept = True
                else:
                    ex, ey, ez = self._fx - self._bx, self._fy - self._by, self._fz - self._bz
                    accept = ex * ex + ey * ey + ez * ez <= limit * limit
            if accept:
                gain = max(1.0 / (n + 1), self._tare_gain)
                before = (rx - self._bx) * dx + (ry - self._by) * dy + (rz - self._bz) * dz
                self._bx += gain * (rx - self._bx)
                self._by += gain * (ry - self._by)
                self._bz += gain * (rz - self._bz)
                after = (rx - self._bx) * dx + (ry - self._by) * dy + (rz - self._bz) * dz
                # Welford's update while gain = 1/n, an exponential average after.
                self._noise_var += gain * (before * after - self._noise_var)
                self._tare_samples = n + 1
                self._bias_array = _read_only(self._bx, self._by, self._bz)

        fx, fy, fz = self._fx - self._bx, self._fy - self._by, self._fz - self._bz
        normal = fx * dx + fy * dy + fz * dz

        # 3. Contact: hysteresis on the force, and never while certainly in free space.
        if plane is not None and certainly_free:
            in_contact = False
        else:
            a = self._alpha
            sigma_f = math.sqrt(self._noise_var * (1.0 - a) / (1.0 + a))
            on = max(p.contact_on_N, p.contact_on_noise_sigmas * sigma_f)
            if self._in_contact:
                in_contact = normal >= on * (p.contact_off_N / p.contact_on_N)
            else:
                in_contact = normal > on
        onset = in_contact and not self._in_contact
        self._in_contact = in_contact

        # 4. Wall estimate: least squares in contact, the ratchet out of contact.
        if plane is not None and p.stiffness_estimation:
            if onset:
                # Contact begins: the tool is at least as deep as the felt force says (the
                # estimate may lag the force, or the ratchet have set the wall at the tool).
                self._delta = max(self._delta, normal / self._k - model_penetration)
                if self._delta + model_penetration > 0.0 and not self._inside_time_s:
                    self._inside_time_s = dt_s
            elif in_contact:
                if self._inside_time_s >= p.estimator_settle_time_s:
                    self._least_squares_step(self._phi1, self._phi2, normal)
                    self._data_age_s = 0.0
            elif penetration > 0.0:
                # No contact felt where the estimated wall says the tool is inside: the wall is
                # at least as deep as the tool.
                self._delta = -model_penetration
                # The tool is now at the estimated wall, not inside it, and every earlier
                # position was outside: the filtered regressors of the moved wall are 0.
                self._phi1 = self._phi2 = 0.0
                self._inside_time_s = 0.0
            penetration = model_penetration + self._delta

        if plane is not None:
            det = self._r11 * self._r22 - self._r12 * self._r12
            k_std = math.sqrt(self._r22 / det) if det > 0.0 else math.inf
        else:
            k_std = math.inf
        self._estimate = ForceEstimate(
            force_world_N=_read_only(fx, fy, fz),
            normal_force_N=normal,
            in_contact=in_contact,
            bias_world_N=self._bias_array,
            stiffness_N_per_m=self._k,
            plane_offset_m=self._delta,
            penetration_m=penetration,
            has_contact_model=plane is not None,
            stiffness_std_N_per_m=k_std,
            noise_std_N=math.sqrt(self._noise_var),
        )
        return self._estimate

    def _least_squares_step(self, phi1: float, phi2: float, force_N: float) -> None:
        """One step of exponentially weighted least squares on ``F_n = phi^T theta``.

        Information form (``R`` the inverse covariance), regressor ``phi = (phi_1, phi_2)``
        (``(x, 1)`` well inside the wall), noise variance ``s^2`` (the larger of the measured one
        and ``estimator_force_std_N^2``), prior ``(theta_0, R_0)``::

            R'     = lambda R + (1 - lambda) R_0 + phi phi^T / s^2
            theta' = R'^-1 (lambda R theta + (1 - lambda) R_0 theta_0 + phi F_n / s^2)

        i.e. the least squares over the samples weighted by ``lambda^age`` plus the prior at a
        constant weight, which bounds ``R`` below by ``R_0`` (no covariance wind-up in a steady
        contact). Then ``theta_1`` is clamped to the bounds, keeping the fitted force
        ``phi^T theta``. The reported stiffness is ``theta_1`` once its posterior standard
        deviation ``sqrt((R'^-1)_11)`` is at most ``stiffness_max_relative_std theta_1``, else
        the last reported one; the reported offset gives the fitted force with it.

        Args:
            phi1: The filtered ``s x``, m (``x`` the model's penetration, ``s`` 1 inside the
                estimated wall, else 0).
            phi2: The filtered ``s``, in (0, 1].
            force_N: The filtered, tared normal force, N.
        """
        p = self.params
        k0 = self._k0
        # Forgetting over time (also the time out of contact since the last sample).
        age = self._data_age_s
        lam = self._lambda if age == self._dt_s else math.exp(-age / p.estimator_forgetting_time_s)
        r11, r12, r22 = self._r11, self._r12, self._r22
        t1, t2 = self._theta1, self._theta2
        w = 1.0 / max(self._noise_var, p.estimator_force_std_N**2)
        forget = 1.0 - lam
        b1 = lam * (r11 * t1 + r12 * t2) + forget * self._prior11 * k0 + w * phi1 * force_N
        b2 = lam * (r12 * t1 + r22 * t2) + w * phi2 * force_N
        r11 = lam * r11 + forget * self._prior11 + w * phi1 * phi1
        r12 = lam * r12 + w * phi1 * phi2
        r22 = lam * r22 + forget * self._prior22 + w * phi2 * phi2
        det = r11 * r22 - r12 * r12  # >= det(R_0) > 0
        self._r11, self._r12, self._r22 = r11, r12, r22
        theta1 = (r22 * b1 - r12 * b2) / det
        theta2 = (r11 * b2 - r12 * b1) / det
        k = min(max(theta1, self._k_min), self._k_max)
        x = phi1 / phi2  # the regressor's penetration
        if k != theta1:
            # Projection onto the bounds that keeps the fitted force.
            theta2 += (theta1 - k) * x
        self._theta1, self._theta2 = k, theta2
        if r22 / det <= (p.stiffness_max_relative_std * k) ** 2:
            self._k, self._delta = k, theta2 / k
        else:
            self._delta = (k * x + theta2) / self._k - x
