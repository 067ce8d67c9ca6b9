"""What the real world adds to Eq. 4's vehicle: estimate errors and gusts, seeded and pure.

**Estimate errors**: what separates LOCAL_POSITION_NED from the truth.

PX4's EKF2 on SIH reports a position and a velocity that wander around the truth (measured against
SIH's ground truth, docs/px4-conformance.md "Estimator"): per axis a slowly varying bias with a
correlation time of seconds, plus a little white noise, and a velocity error that is not the
derivative of the position error (over 2 s windows the reported velocity integrates to 0.4 m
away from the reported displacement; the truth's to 0.02 m). So each of position, velocity and
attitude carries its own first-order Gauss-Markov (Ornstein-Uhlenbeck) error per axis, stepped
exactly at any interval,

    b(t + h) = b(t) exp(-h / tau) + sigma sqrt(1 - exp(-2 h / tau)) w,   w ~ N(0, 1),

started from its stationary distribution (PX4's z at rest is never 0: -0.5..+0.4 m across
boots), plus white noise on position and velocity. Pure and seeded; the emulator
(:mod:`sim.emulator.fleet`) and the offline study (:mod:`sim.study.runner`) both draw from here.
Axes are the
local NED frame's (north, east, down) and FRD roll, pitch, yaw.

**Gusts**: an external acceleration per vehicle and axis, first-order Gauss-Markov with sigma
``wind`` (m/s^2) and a correlation time of :data:`GUST_TIME_CONSTANT_S`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gcs.core.mission import Estimator

GUST_TIME_CONSTANT_S = 2.0
SMOOTHING_S = 1.0  # the estimate errors' smoothing (s), see EstimateErrors


class ErrorModel(NamedTuple):
    """Sigmas (3,) and correlation times of the wandering errors; white-noise sigmas."""

    position_sigma: np.ndarray
    position_tau: np.ndarray
    velocity_sigma: np.ndarray
    velocity_tau: np.ndarray
    attitude_sigma: np.ndarray
    attitude_tau: np.ndarray
    attitude_bias: np.ndarray
    attitude_offset: np.ndarray
    white_position: float
    white_velocity: float

    @classmethod
    def from_mission(cls, e: Estimator) -> ErrorModel:
        return cls(
            np.array(e.position_sigma_m, dtype=float),
            np.array(e.position_tau_s, dtype=float),
            np.array(e.velocity_sigma_mps, dtype=float),
            np.array(e.velocity_tau_s, dtype=float),
            np.array(e.attitude_sigma_rad, dtype=float),
            np.array(e.attitude_tau_s, dtype=float),
            np.array(e.attitude_bias_rad, dtype=float),
            np.array(e.attitude_offset_rad, dtype=float),
            e.white_position_m,
            e.white_velocity_mps,
        )

    @classmethod
    def px4(cls) -> ErrorModel:
        """The default ``[vehicle.estimator]``: PX4 EKF2 on SIH."""
        return cls.from_mission(Estimator())

    @classmethod
    def ideal(cls) -> ErrorModel:
        """No error at all: the estimate is the truth (``sim serve --ideal``)."""
        ones = np.ones(3)
        zeros = np.zeros(3)
        return cls(zeros, ones, zeros, ones, zeros, ones, zeros, zeros, 0.0, 0.0)

    def white_only(self) -> ErrorModel:
        """Only this model's white noise (``--ideal --noise``: the old white sensor noise)."""
        return self._replace(
            position_sigma=np.zeros(3),
            velocity_sigma=np.zeros(3),
            attitude_sigma=np.zeros(3),
            attitude_bias=np.zeros(3),
            attitude_offset=np.zeros(3),
        )

    @property
    def is_ideal(self) -> bool:
        return not (
            self.position_sigma.any()
            or self.velocity_sigma.any()
            or self.attitude_sigma.any()
            or self.attitude_bias.any()
            or self.attitude_offset.any()
            or self.white_position
            or self.white_velocity
        )


class Errors(NamedTuple):
    """One draw of every vehicle's estimate error, (N, 3) each."""

    position: np.ndarray  # m, NED
    velocity: np.ndarray  # m/s, NED
    attitude: np.ndarray  # rad, roll / pitch / yaw


class EstimateErrors:
    """The error processes of ``n`` vehicles; :meth:`step` advances them by ``h`` seconds.

    Each wandering error is a Gauss-Markov bias seen through a first-order smoothing of
    ``SMOOTHING_S``: an EKF's error is smooth (its autocorrelation is 0.99 after 0.1 s), where a
    bare Gauss-Markov process has a white derivative of which a law would differentiate."""

    def __init__(self, model: ErrorModel, n: int, rng: np.random.Generator) -> None:
        self.model = model
        self._rng = rng
        m = model
        self._taus = (m.position_tau, m.velocity_tau, m.attitude_tau)
        # The bias is scaled so that the smoothed error keeps the sigma asked for.
        self._sigmas = tuple(
            np.asarray(sigma) * np.sqrt((tau + SMOOTHING_S) / tau)
            for tau, sigma in zip(
                self._taus, (m.position_sigma, m.velocity_sigma, m.attitude_sigma), strict=True
            )
        )
        self._bias = [rng.normal(size=(n, 3)) * sigma for sigma in self._sigmas]
        self._smooth = [b.copy() for b in self._bias]
        self._attitude_bias = rng.normal(size=(n, 3)) * m.attitude_bias + m.attitude_offset
        for k, tau in enumerate(self._taus):  # stationary: the smoothed error's own sigma
            self._smooth[k] *= np.sqrt(tau / (tau + SMOOTHING_S))
        self.current = self._with_white()

    def step(self, h: float) -> Errors:
        """Advance every process by ``h`` seconds; returns (and keeps) the new errors."""
        if self.model.is_ideal:
            return self.current
        follow = 1.0 - np.exp(-h / SMOOTHING_S)
        for k, (tau, sigma) in enumerate(zip(self._taus, self._sigmas, strict=True)):
            self._bias[k] = gauss_markov_step(self._bias[k], h, tau, sigma, self._rng)
            self._smooth[k] = self._smooth[k] + follow * (self._bias[k] - self._smooth[k])
        self.current = self._with_white()
        return self.current

    def _with_white(self) -> Errors:
        m = self.model
        pos, vel, att = self._smooth
        if m.white_position > 0:
            pos = pos + self._rng.normal(0.0, m.white_position, pos.shape)
        if m.white_velocity > 0:
            vel = vel + self._rng.normal(0.0, m.white_velocity, vel.shape)
        return Errors(pos, vel, att + self._attitude_bias)


def gauss_markov_step(
    b: np.ndarray,
    h: float,
    tau: np.ndarray | float,
    sigma: np.ndarray | float,
    rng: np.random.Generator,
) -> np.ndarray:
    """b(t + h) of a first-order Gauss-Markov process of correlation time ``tau``."""
    decay = np.exp(-h / tau)
    return b * decay + np.asarray(sigma) * np.sqrt(1.0 - decay * decay) * rng.normal(size=b.shape)


class Gusts:
    """Gust accelerations (3, N) in the frame of the caller (ENU in the emulator and study)."""

    def __init__(self, sigma: float, n: int, rng: np.random.Generator) -> None:
        self.sigma = sigma
        self._rng = rng
        self.current = np.zeros((3, n))

    def step(self, h: float) -> np.ndarray:
        if self.sigma > 0:
            self.current = gauss_markov_step(
                self.current, h, GUST_TIME_CONSTANT_S, self.sigma, self._rng
            )
        return self.current
