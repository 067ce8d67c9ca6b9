"""Fits of PX4 SITL behaviour to tune the emulator against: response, estimator, closed loop.

Pure numpy. Three kinds of figures, each from one function:

* :func:`response_fit`: how the vehicle's horizontal acceleration follows acceleration setpoints,
  ``a(t) = gain * a_cmd(t - lag) - drag * v(t) + c_axis`` (N and E pooled, one constant per axis).
* :func:`estimator_error`: LOCAL_POSITION_NED against SIH truth, per axis RMS, mean, corner
  frequency of a first-order (Lorentzian) spectrum and 1/e autocorrelation time; and
  :func:`attitude_error`, ATTITUDE against the truth quaternion.
* :func:`flight_metrics`: the closed-loop figures of a ground-station ``ticks.csv`` (RMSE after
  10 s of formation, final error, commanded acceleration), the same as ``report.json``'s.

:func:`load_flight` reads the fixtures that ``tests/fixtures/px4/flights/extract.py`` makes from
the PX4 flights; :func:`read_ticks` reads a ticks.csv (PX4 or emulator flight alike).
Frames: vehicle data is in that vehicle's local NED; ticks.csv is in the shared ENU frame.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs.core.frames import euler_to_quaternion, quaternion_to_euler, wrap_pi
from gcs.core.metrics import AFTER_S

FloatArray = NDArray[np.float64]
Window = tuple[float, float]

FIXTURES = Path(__file__).resolve().parents[2] / "tests" / "fixtures" / "px4" / "flights"
AIRBORNE_M = 0.5  # truth height above the first truth sample that counts as airborne


# --------------------------------------------------------------------------- helpers


def _in_windows(t: FloatArray, windows: Sequence[Window] | None) -> NDArray[np.bool_]:
    if windows is None:
        return np.ones(t.shape, bool)
    m = np.zeros(t.shape, bool)
    for lo, hi in windows:
        m |= (t >= lo) & (t <= hi)
    return m


def mask_windows(t: ArrayLike, mask: ArrayLike) -> list[Window]:
    """The contiguous runs of ``mask`` over samples ``t`` as (start, end) windows."""
    tt, mm = np.asarray(t, float), np.asarray(mask, bool)
    out: list[Window] = []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mm.astype(int), [0]])))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        out.append((float(tt[a]), float(tt[b - 1])))
    return out


def intersect(a: Sequence[Window], b: Sequence[Window]) -> list[Window]:
    """Intersection of two lists of windows."""
    out = []
    for lo1, hi1 in a:
        for lo2, hi2 in b:
            lo, hi = max(lo1, lo2), min(hi1, hi2)
            if hi > lo:
                out.append((lo, hi))
    return sorted(out)


def zoh(t_src: FloatArray, y: FloatArray, t: FloatArray) -> FloatArray:
    """Zero-order hold of samples ``y`` (n, ...) at ``t_src`` evaluated at ``t`` (the setpoint
    PX4 holds is the last one received); before the first sample the first value."""
    i = np.clip(np.searchsorted(t_src, t, side="right") - 1, 0, len(t_src) - 1)
    return y[i]


def interp_rows(t_src: ArrayLike, y: ArrayLike, t: ArrayLike) -> FloatArray:
    """Linear interpolation of each column of ``y`` (n, c) from ``t_src`` to ``t``."""
    ts, yy, tt = np.asarray(t_src, float), np.asarray(y, float), np.asarray(t, float)
    if yy.ndim == 1:
        return np.interp(tt, ts, yy)
    return np.column_stack([np.interp(tt, ts, yy[:, j]) for j in range(yy.shape[1])])


# --------------------------------------------------------------------------- response fit


def first_order_lag(u: FloatArray, dt: float, tau: float) -> FloatArray:
    """``y' = (u - y) / tau`` on a uniform grid (``u`` held over each step, exact), y0 = u0."""
    if tau <= 0:
        return u
    alpha = 1.0 - np.exp(-dt / tau)
    y = np.empty_like(u)
    y[0] = u[0]
    for i in range(1, len(u)):
        y[i] = y[i - 1] + alpha * (u[i - 1] - y[i - 1])
    return y


@dataclass(frozen=True)
class ResponseFit:
    """``a = gain * F[a_cmd](t - lag_s) - drag_per_s * v + offset`` (horizontal, N and E pooled),
    ``F`` a first-order lag of time constant ``tau_s`` (identity when 0)."""

    gain: float
    lag_s: float
    drag_per_s: float
    r2: float
    n: int = 0
    offset: tuple[float, float] = (0.0, 0.0)  # per-axis constant (N, E), m/s^2
    tau_s: float = 0.0  # first-order lag on a_cmd (0: pure delay)


def response_fit(
    t: ArrayLike,
    a_cmd: ArrayLike,
    v: ArrayLike,
    *,
    t_cmd: ArrayLike | None = None,
    windows: Sequence[Window] | None = None,
    smooth_s: float = 0.08,
    lags_s: ArrayLike | None = None,
    constant: bool = True,
    taus_s: ArrayLike = (0.0,),
    fine_hz: float = 1000.0,
) -> ResponseFit:
    """Least-squares fit of the horizontal acceleration response to acceleration setpoints.

    ``v`` (n, >=2) is the measured velocity (N, E first) at times ``t``; ``a_cmd`` (m, >=2) the
    commanded acceleration at ``t_cmd`` (default ``t``), held between setpoints (zero-order
    hold, as PX4 holds the last setpoint). The measured acceleration is dv/dt smoothed by a box
    of about ``smooth_s``: ``(v[i+k] - v[i-k]) / (t[i+k] - t[i-k])`` at the samples themselves,
    and the regressors are the exact averages over the same interval of the held (optionally
    first-order-lagged) command shifted by the lag and of ``v`` (trapezoid), so the model holds
    for the averaged signals without bias. (Resampling ``v`` on a uniform grid and
    differentiating it low-passes the measured acceleration but not a point-sampled command:
    on a synthetic plant with gain 0.86, drag 0.72 that gave 0.84 / 0.70.) The command is
    integrated on a ``fine_hz`` grid. Only intervals with both ends inside ``windows``
    (airborne, formation phase: the caller's choice) enter the fit. For each lag of ``lags_s``
    (default 0..0.5 s by 0.01 s), and each first-order-lag time constant of ``taus_s`` (default
    none), ordinary least squares on the N and E rows pooled, regressors command, ``v`` and one
    constant per axis (``constant=False``: none); the least residual wins.
    """
    tv, vv = np.asarray(t, float), np.asarray(v, float)[:, :2]
    tc = tv if t_cmd is None else np.asarray(t_cmd, float)
    ac = np.asarray(a_cmd, float)[:, :2]
    lags = np.round(np.arange(0.0, 0.5001, 0.01), 4) if lags_s is None else np.asarray(lags_s)
    k = max(1, round(smooth_s / 2 / float(np.median(np.diff(tv)))))
    i = np.arange(k, len(tv) - k)
    lo, hi = tv[i - k], tv[i + k]
    span = hi - lo
    a_meas = (vv[i + k] - vv[i - k]) / span[:, None]
    big_v = np.vstack(
        [np.zeros((1, 2)), np.cumsum(0.5 * (vv[1:] + vv[:-1]) * np.diff(tv)[:, None], 0)]
    )
    v_avg = (big_v[i + k] - big_v[i - k]) / span[:, None]
    use = _in_windows(lo, windows) & _in_windows(hi, windows)
    use &= (lo - lags.max() >= tc[0]) & (hi <= tc[-1])
    n = int(use.sum())
    if n < 4:
        raise ValueError("no samples in the windows")
    y = a_meas[use].T.reshape(-1)
    ones = np.concatenate([np.ones(n), np.zeros(n)])
    dtf = 1.0 / fine_hz
    fine = np.arange(tc[0], tc[-1] + dtf, dtf)
    held = zoh(tc, ac, fine)
    best: tuple[float, float, float, FloatArray] | None = None
    for tau in np.atleast_1d(np.asarray(taus_s, float)):
        u = first_order_lag(held, dtf, float(tau))
        big_u = np.vstack([np.zeros((1, 2)), np.cumsum(u[:-1] * dtf, axis=0)])
        for lag in lags:
            lo_u = interp_rows(fine, big_u, lo[use] - lag)
            hi_u = interp_rows(fine, big_u, hi[use] - lag)
            c_avg = (hi_u - lo_u) / span[use][:, None]
            cols = [c_avg.T.reshape(-1), v_avg[use].T.reshape(-1)]
            x = np.column_stack([*cols, ones, ones[::-1]] if constant else cols)
            coef, *_ = np.linalg.lstsq(x, y, rcond=None)
            ss = float(((y - x @ coef) ** 2).sum())
            if best is None or ss < best[0]:
                best = (ss, float(lag), float(tau), coef)
    assert best is not None
    ss, lag, tau, coef = best
    sst = float(((y - y.mean()) ** 2).sum())
    return ResponseFit(
        gain=float(coef[0]),
        lag_s=lag,
        drag_per_s=float(-coef[1]),
        r2=1.0 - ss / sst,
        n=n,
        offset=(float(coef[2]), float(coef[3])) if constant else (0.0, 0.0),
        tau_s=tau,
    )


# --------------------------------------------------------------------------- estimator error


@dataclass(frozen=True)
class AxisError:
    """One error signal: RMS (headline, nothing removed), mean, RMS with the mean removed (std),
    Lorentzian corner frequency of its Welch spectrum and 1/e autocorrelation time (a 20-40 s
    record resolves neither well for tau ~ 3 s: see :func:`pooled_spectrum`). ``corner_hz`` is
    NaN when the fit puts it below the first frequency bin (not resolved)."""

    rms: float
    mean: float
    std: float
    corner_hz: float
    tau_s: float


@dataclass(frozen=True)
class EstimatorStats:
    """Estimate minus truth per axis (N, E, D) for position and velocity, and the time shift of
    the estimate that minimises its velocity error (``lag_s`` > 0: the estimate lags)."""

    pos: tuple[AxisError, AxisError, AxisError]
    vel: tuple[AxisError, AxisError, AxisError]
    n: int
    duration_s: float
    lag_s: float = 0.0


def welch_psd(x: ArrayLike, fs: float, nperseg: int | None = None) -> tuple[FloatArray, FloatArray]:
    """One-sided Welch PSD (units^2/Hz): Hann windows of ``nperseg`` samples (default a third of
    the record, at least 8), 50 % overlap, each segment's mean removed."""
    y = np.asarray(x, float)
    n = len(y)
    seg = max(8, n // 3) if nperseg is None else min(nperseg, n)
    step = max(1, seg // 2)
    w = np.hanning(seg + 2)[1:-1]  # periodic-ish Hann without zero end points
    scale = 1.0 / (fs * (w**2).sum())
    acc = np.zeros(seg // 2 + 1)
    count = 0
    for start in range(0, n - seg + 1, step):
        s = y[start : start + seg]
        p = np.abs(np.fft.rfft((s - s.mean()) * w)) ** 2 * scale
        acc += p
        count += 1
    psd = acc / max(count, 1)
    psd[1:] *= 2.0
    if seg % 2 == 0:
        psd[-1] /= 2.0
    return np.asarray(np.fft.rfftfreq(seg, 1.0 / fs), dtype=np.float64), psd


def lorentzian_corner(
    f: ArrayLike, psd: ArrayLike, f_grid: ArrayLike | None = None
) -> tuple[float, float, float]:
    """Fit ``S(f) = S0 / (1 + (f / fc)^2) + W`` to a one-sided PSD (the zero bin skipped): for
    each ``fc`` of a log-spaced grid (default 240 points from a tenth of the first bin to the
    Nyquist frequency), ``S0``, ``W`` >= 0 by least squares on the relative residual, then the
    ``fc`` with the least squared log residual. Returns (fc, S0, W). Needs an averaged PSD (a
    few Welch segments at least); an ``fc`` below the first bin means "not resolved"."""
    ff, pp = np.asarray(f, float)[1:], np.asarray(psd, float)[1:]
    keep = pp > 0
    ff, pp = ff[keep], pp[keep]
    if len(ff) < 3:
        return float("nan"), 0.0, 0.0
    grid = np.geomspace(ff[0] / 10, ff[-1], 240) if f_grid is None else np.asarray(f_grid, float)
    best = (np.inf, float("nan"), 0.0, 0.0)
    ones = np.ones_like(pp)
    for fc in grid:
        lor = 1.0 / (1.0 + (ff / fc) ** 2)
        a = np.column_stack([lor / pp, 1.0 / pp])
        coef, *_ = np.linalg.lstsq(a, ones, rcond=None)
        s0, wf = max(coef[0], 0.0), max(coef[1], 0.0)
        if s0 == 0.0 or wf == 0.0:  # refit with the clipped term dropped
            col = a[:, 0:1] if wf == 0.0 else a[:, 1:2]
            c1 = max(float(np.linalg.lstsq(col, ones, rcond=None)[0][0]), 0.0)
            s0, wf = (c1, 0.0) if wf == 0.0 else (0.0, c1)
        model = s0 * lor + wf
        if np.any(model <= 0):
            continue
        cost = float(((np.log(model) - np.log(pp)) ** 2).sum())
        if cost < best[0]:
            best = (cost, float(fc), float(s0), float(wf))
    return best[1], best[2], best[3]


def autocorrelation_time(x: ArrayLike, fs: float) -> float:
    """First lag (s, linearly interpolated) where the biased autocorrelation of the mean-removed
    ``x`` falls below 1/e; NaN if it never does."""
    y = np.asarray(x, float)
    y = y - y.mean()
    n = len(y)
    spec = np.fft.rfft(y, 2 * n)
    acf = np.fft.irfft(np.abs(spec) ** 2)[:n]
    if acf[0] <= 0:
        return float("nan")
    rho = acf / acf[0]
    below = np.flatnonzero(rho < np.exp(-1.0))
    if len(below) == 0:
        return float("nan")
    k = int(below[0])
    r0, r1 = rho[k - 1], rho[k]
    frac = (r0 - np.exp(-1.0)) / (r0 - r1)
    return float((k - 1 + frac) / fs)


def axis_error(e: ArrayLike, fs: float, nperseg: int | None = None) -> AxisError:
    """:class:`AxisError` of one uniformly sampled error signal."""
    y = np.asarray(e, float)
    f, p = welch_psd(y, fs, nperseg)
    fc = lorentzian_corner(f, p)[0]
    return AxisError(
        rms=float(np.sqrt(np.mean(y**2))),
        mean=float(y.mean()),
        std=float(y.std()),
        corner_hz=fc if fc >= f[1] else float("nan"),
        tau_s=autocorrelation_time(y, fs),
    )


def pooled_spectrum(
    records: Sequence[ArrayLike], fs: float, nperseg: int | None = None
) -> tuple[float, float]:
    """Corner frequency and 1/e time of several records of one error process pooled (e.g. the N
    and E errors of the four vehicles of a flight): the Welch PSDs (common ``nperseg``, default
    half the shortest record) averaged, then :func:`lorentzian_corner`; the autocorrelations
    (each normalised, up to the shortest length) averaged, then the 1/e crossing. The corner is
    NaN when the fit puts it below the first frequency bin (not resolved by the records)."""
    recs = [np.asarray(r, float) for r in records]
    m = min(len(r) for r in recs)
    seg = max(8, m // 2) if nperseg is None else nperseg
    psds = [welch_psd(r, fs, seg) for r in recs]
    fc = lorentzian_corner(psds[0][0], np.mean([p for _, p in psds], axis=0))[0]
    fc = fc if fc >= psds[0][0][1] else float("nan")
    rho = np.zeros(m)
    for r in recs:
        y = r - r.mean()
        acf = np.fft.irfft(np.abs(np.fft.rfft(y, 2 * len(y))) ** 2)[:m]
        rho += acf / acf[0] / len(recs)
    below = np.flatnonzero(rho < np.exp(-1.0))
    if len(below) == 0:
        return fc, float("nan")
    k = int(below[0])
    frac = (rho[k - 1] - np.exp(-1.0)) / (rho[k - 1] - rho[k])
    return fc, float((k - 1 + frac) / fs)


def estimator_error(
    t: ArrayLike,
    est: ArrayLike,
    truth: ArrayLike,
    *,
    t_truth: ArrayLike | None = None,
    window: Window | None = None,
    rate_hz: float = 25.0,
    nperseg: int | None = None,
    lags_s: ArrayLike | None = None,
) -> EstimatorStats:
    """Error statistics of a state estimate (n, 6: x, y, z, vx, vy, vz NED) against truth
    (m, 6) at ``t_truth`` (default ``t``).

    The estimate is interpolated linearly to a uniform ``rate_hz`` grid over ``window`` (default
    the common span), the truth too. Per axis the RMS with nothing removed (the headline: what a
    controller on the estimate sees), the mean, the RMS with the mean removed, the Lorentzian
    corner of the Welch PSD of the error and its 1/e autocorrelation time (both of the
    mean-removed error). ``lag_s``: the shift of the estimate in time (grid ``lags_s``, default
    -0.2..0.2 s by 0.005 s) that minimises the N+E velocity error RMS; the statistics are at
    zero shift (arrival times as logged).
    """
    te, ee = np.asarray(t, float), np.asarray(est, float)
    tt = te if t_truth is None else np.asarray(t_truth, float)
    tr = np.asarray(truth, float)
    lo, hi = (max(te[0], tt[0]), min(te[-1], tt[-1])) if window is None else window
    lo, hi = max(lo, te[0], tt[0]), min(hi, te[-1], tt[-1])
    grid = np.arange(lo, hi, 1.0 / rate_hz)
    truth_g = interp_rows(tt, tr[:, :6], grid)
    err = interp_rows(te, ee[:, :6], grid) - truth_g
    stats = [axis_error(err[:, j], rate_hz, nperseg) for j in range(6)]
    lags = np.arange(-0.2, 0.2001, 0.005) if lags_s is None else np.asarray(lags_s, float)
    costs = [
        float(np.mean((interp_rows(te, ee[:, 3:5], grid + lag) - truth_g[:, 3:5]) ** 2))
        for lag in lags
    ]
    return EstimatorStats(
        pos=(stats[0], stats[1], stats[2]),
        vel=(stats[3], stats[4], stats[5]),
        n=len(grid),
        duration_s=float(hi - lo),
        lag_s=float(lags[int(np.argmin(costs))]),
    )


@dataclass(frozen=True)
class AttitudeStats:
    """ATTITUDE against truth: tilt error (angle between the gravity directions in the two body
    frames: roll/pitch error, blind to yaw) RMS and max, yaw error (estimate - truth) mean and
    RMS, all in degrees."""

    tilt_rms_deg: float
    tilt_max_deg: float
    yaw_mean_deg: float
    yaw_rms_deg: float
    n: int


def _down_in_body(q: FloatArray) -> FloatArray:
    """NED's down axis in body axes (the third row of the body-to-NED rotation)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.column_stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])


def attitude_error(
    t_att: ArrayLike,
    euler: ArrayLike,
    t_truth: ArrayLike,
    q_truth: ArrayLike,
    *,
    window: Window | None = None,
) -> AttitudeStats:
    """ATTITUDE (roll, pitch, yaw of FRD in NED) against truth quaternions (w, x, y, z, body to
    NED), compared at the truth samples inside ``window`` (the estimate interpolated, yaw
    unwrapped first)."""
    ta, ea = np.asarray(t_att, float), np.asarray(euler, float).copy()
    tq, qq = np.asarray(t_truth, float), np.asarray(q_truth, float)
    ea[:, 2] = np.unwrap(ea[:, 2])
    keep = (tq >= ta[0]) & (tq <= ta[-1]) & _in_windows(tq, [window] if window else None)
    tq, qq = tq[keep], qq[keep] / np.linalg.norm(qq[keep], axis=1, keepdims=True)
    e = interp_rows(ta, ea, tq)
    qe = euler_to_quaternion(e)
    cos_tilt = np.clip((_down_in_body(qe) * _down_in_body(qq)).sum(axis=1), -1.0, 1.0)
    tilt = np.degrees(np.arccos(cos_tilt))
    yaw = np.degrees(wrap_pi(e[:, 2] - quaternion_to_euler(qq)[:, 2]))
    return AttitudeStats(
        tilt_rms_deg=float(np.sqrt(np.mean(tilt**2))),
        tilt_max_deg=float(tilt.max()),
        yaw_mean_deg=float(yaw.mean()),
        yaw_rms_deg=float(np.sqrt(np.mean(yaw**2))),
        n=len(tq),
    )


# --------------------------------------------------------------------------- closed loop


@dataclass(frozen=True)
class Ticks:
    """A ground-station tick log: ``t`` (ground-station clock), ``phase``, ``formation_t`` (NaN
    outside the formation), per slot ``err`` (n, K), ``accel`` (n, K, 3 ENU), ``active`` (n, K)."""

    t: FloatArray
    phase: NDArray[np.str_]
    formation_t: FloatArray
    err: FloatArray
    accel: FloatArray
    active: NDArray[np.bool_]


def read_ticks(path: str | Path) -> Ticks:
    """Read a ticks.csv of this ground station (PX4 and emulator flights alike)."""
    with Path(path).open(newline="") as f:
        rows = list(csv.reader(f))
    head, body = rows[0], rows[1:]
    col = {name: j for j, name in enumerate(head)}
    k = sum(1 for name in head if name.startswith("err"))

    def num(name: str) -> FloatArray:
        j = col[name]
        return np.array([float(r[j]) if r[j] != "" else np.nan for r in body])

    return Ticks(
        t=num("t"),
        phase=np.array([r[col["phase"]] for r in body]),
        formation_t=num("formation_t"),
        err=np.column_stack([num(f"err{i}") for i in range(k)]),
        accel=np.stack(
            [np.column_stack([num(f"{a}{i}") for a in ("ax", "ay", "az")]) for i in range(k)],
            axis=1,
        ),
        active=np.column_stack([num(f"active{i}") for i in range(k)]) > 0.5,
    )


@dataclass(frozen=True)
class VehicleMetrics:
    """Closed-loop figures of one slot over the formation phase: position RMSE (all of it and
    from formation_t >= 10 s), final error, commanded acceleration (ENU) mean and RMS per axis
    and of the norm."""

    slot: int
    rmse_m: float
    rmse_after_10s_m: float
    final_err_m: float
    acc_mean: tuple[float, float, float]
    acc_rms: tuple[float, float, float]
    acc_norm_mean: float
    acc_norm_rms: float


def flight_metrics(ticks: Ticks, after_s: float = AFTER_S) -> list[VehicleMetrics]:
    """Per slot metrics as gcs.report computes them: samples of the formation phase where the
    slot is active and its error finite; RMSE after ``after_s`` of formation time; the final
    error is the last such sample's. Acceleration over the same formation samples (finite)."""
    form = (ticks.phase == "formation") & np.isfinite(ticks.formation_t)
    out = []
    for k in range(ticks.err.shape[1]):
        e = ticks.err[:, k]
        ok = form & ticks.active[:, k] & np.isfinite(e)
        after = ok & (ticks.formation_t >= after_s)
        a = ticks.accel[:, k, :]
        ok_a = ok & np.isfinite(a).all(axis=1)
        aa = a[ok_a]
        norm = np.linalg.norm(aa, axis=1)
        rms = np.sqrt((aa**2).mean(axis=0))
        out.append(
            VehicleMetrics(
                slot=k,
                rmse_m=float(np.sqrt(np.mean(e[ok] ** 2))) if ok.any() else float("nan"),
                rmse_after_10s_m=float(np.sqrt(np.mean(e[after] ** 2)))
                if after.any()
                else float("nan"),
                final_err_m=float(e[ok][-1]) if ok.any() else float("nan"),
                acc_mean=(float(aa[:, 0].mean()), float(aa[:, 1].mean()), float(aa[:, 2].mean())),
                acc_rms=(float(rms[0]), float(rms[1]), float(rms[2])),
                acc_norm_mean=float(norm.mean()),
                acc_norm_rms=float(np.sqrt((norm**2).mean())),
            )
        )
    return out


# --------------------------------------------------------------------------- fixtures


@dataclass(frozen=True)
class Vehicle:
    """One vehicle of a fixture; times are seconds since the flight's ``t0`` (wall clock), all
    vectors in the vehicle's own local NED."""

    sysid: int
    slot: int
    origin: tuple[int, int, int]  # GPS_GLOBAL_ORIGIN lat, lon (degE7), alt (mm)
    lpn_t: FloatArray
    lpn_boot_ms: FloatArray
    lpn: FloatArray  # (n, 6) x, y, z, vx, vy, vz
    att_t: FloatArray
    att: FloatArray  # (n, 3) roll, pitch, yaw
    spt_t: FloatArray
    spt_mask: NDArray[np.int64]
    spt_vel: FloatArray  # (n, 3)
    spt_acc: FloatArray  # (n, 3) afx, afy, afz
    spt_yaw: FloatArray
    sat_t: FloatArray
    sat_q: FloatArray  # (n, 4)
    sat_thrust: FloatArray
    truth_t: FloatArray
    truth: FloatArray  # (n, 6) x, y, z, vx, vy, vz
    truth_q: FloatArray  # (n, 4) w, x, y, z body to NED

    def airborne(self, min_height_m: float = AIRBORNE_M) -> list[Window]:
        """Windows where the truth is ``min_height_m`` above its first sample (on the ground)."""
        h = self.truth[0, 2] - self.truth[:, 2]
        return mask_windows(self.truth_t, h > min_height_m)


@dataclass(frozen=True)
class Flight:
    """A fixture: metadata, vehicles (by sysid order), formation-phase ticks."""

    name: str
    meta: dict[str, Any]
    vehicles: list[Vehicle]
    ticks: Ticks | None = None
    report: dict[str, Any] = field(default_factory=dict)

    @property
    def formation(self) -> Window:
        """Formation phase (s since t0, wall clock)."""
        lo, hi = self.meta["phases"]["formation"]
        return float(lo), float(hi)

    def vehicle(self, sysid: int) -> Vehicle:
        return next(v for v in self.vehicles if v.sysid == sysid)


def _unshuffle(b: NDArray[np.uint8]) -> FloatArray:
    n, c = b.shape[2], b.shape[1]
    return np.ascontiguousarray(b.transpose(2, 1, 0)).view(np.float32).reshape(n, c).astype(float)


def load_flight(name_or_path: str | Path) -> Flight:
    """Load a fixture ``tests/fixtures/px4/flights/<name>.npz`` (a name or a path)."""
    p = Path(name_or_path)
    if p.suffix != ".npz":
        p = FIXTURES / f"{name_or_path}.npz"
    z = np.load(p)
    meta = json.loads(str(z["meta"]))
    slots = {int(k): v for k, v in meta.get("slots", {}).items()}

    def arr(key: str, ncol: int) -> FloatArray:
        return _unshuffle(z[key]) if key in z.files else np.zeros((0, ncol))

    vehicles = []
    for sysid in meta["sysids"]:
        s = f"s{sysid}_"
        lpn, att, spt = arr(s + "lpn", 8), arr(s + "att", 4), arr(s + "spt", 9)
        sat, tru = arr(s + "sat", 6), arr(s + "truth", 11)
        o = z[s + "origin"]
        vehicles.append(
            Vehicle(
                sysid=int(sysid),
                slot=slots.get(int(sysid), 0),
                origin=(int(o[0]), int(o[1]), int(o[2])),
                lpn_t=lpn[:, 0],
                lpn_boot_ms=lpn[:, 1],
                lpn=lpn[:, 2:8],
                att_t=att[:, 0],
                att=att[:, 1:4],
                spt_t=spt[:, 0],
                spt_mask=spt[:, 1].astype(np.int64),
                spt_vel=spt[:, 2:5],
                spt_acc=spt[:, 5:8],
                spt_yaw=spt[:, 8],
                sat_t=sat[:, 0],
                sat_q=sat[:, 1:5],
                sat_thrust=sat[:, 5],
                truth_t=tru[:, 0],
                truth=tru[:, 1:7],
                truth_q=tru[:, 7:11],
            )
        )
    ticks = None
    if "ticks" in z.files:
        raw = z["ticks"].astype(np.int64)
        missing = raw == np.iinfo(np.int32).min
        raw[:, 0] = np.cumsum(raw[:, 0])
        raw[:, 1] = raw[:, 0] - raw[:, 1]
        val = np.where(missing, np.nan, raw * 1e-4)
        k = (val.shape[1] - 2) // 5
        per = val[:, 2:].reshape(len(val), k, 5)
        ticks = Ticks(
            t=val[:, 0],
            phase=np.full(len(val), "formation"),
            formation_t=val[:, 1],
            err=per[:, :, 0],
            accel=per[:, :, 1:4],
            active=per[:, :, 4] > 0.5,
        )
    report_path = p.with_suffix(".report.json")
    report = json.loads(report_path.read_text()) if report_path.exists() else {}
    return Flight(name=meta["folder"], meta=meta, vehicles=vehicles, ticks=ticks, report=report)


# --------------------------------------------------------------------------- PX4 figures

FLIGHTS = (
    "tetra-paper-accel",
    "tetra-improved-accel",
    "tetra-improved-attitude",
    "tetra-improved-velocity",
    "tetra-paper-velocity",
    "hover-improved-accel",
    "line-improved-accel",
)


TAUS = np.round(np.arange(0.0, 0.31, 0.02), 3)  # the delay + first-order-lag model's grid


def fit_window(flight: Flight, vehicle: Vehicle) -> list[Window]:
    """The analysis window of every figure below: the formation phase while airborne (truth
    more than :data:`AIRBORNE_M` above its first sample)."""
    return intersect([flight.formation], vehicle.airborne())


def offboard_acceleration_fit(**kwargs: Any) -> ResponseFit:
    """response_fit on the offboard_acceleration fixture's truth, over FACTS.md's windows: every
    acceleration-only (type_mask 2111) span from 0.5 s after its start (ground included)."""
    f = load_flight("offboard_acceleration")
    v = f.vehicles[0]
    wins = [(a + 0.5, b) for a, b in f.meta["acc_spans"]]
    return response_fit(
        v.truth_t, v.spt_acc, v.truth[:, 3:6], t_cmd=v.spt_t, windows=wins, **kwargs
    )


def flight_figures(name: str, with_tau: bool = True) -> dict[str, Any]:
    """Every figure of one flight fixture (see :func:`main` for the table); ``with_tau=False``
    skips the (slower) delay + first-order-lag fit."""
    f = load_flight(name)
    accel = f.meta["command"] == "acceleration"
    out: dict[str, Any] = {"name": name, "command": f.meta["command"], "vehicles": []}
    errs: dict[str, list[FloatArray]] = {"pos_h": [], "pos_v": [], "vel_h": [], "vel_v": []}
    metrics = flight_metrics(f.ticks) if f.ticks is not None else []
    for v in f.vehicles:
        win = fit_window(f, v)[0]
        row: dict[str, Any] = {"sysid": v.sysid, "window": win}
        if accel:
            fit = partial(
                response_fit, v.truth_t, v.spt_acc, v.truth[:, 3:6], t_cmd=v.spt_t, windows=[win]
            )
            row["fit"] = fit()
            row["fit_nc"] = fit(constant=False)
            if with_tau:
                row["fit_tau"] = fit(taus_s=TAUS)
        row["est"] = estimator_error(v.lpn_t, v.lpn, v.truth, t_truth=v.truth_t, window=win)
        row["att"] = attitude_error(v.att_t, v.att, v.truth_t, v.truth_q, window=win)
        row["cl"] = metrics[v.slot] if metrics else None
        grid = np.arange(win[0], win[1], 1 / 25.0)
        e = interp_rows(v.lpn_t, v.lpn, grid) - interp_rows(v.truth_t, v.truth, grid)
        errs["pos_h"] += [e[:, 0], e[:, 1]]
        errs["pos_v"] += [e[:, 2]]
        errs["vel_h"] += [e[:, 3], e[:, 4]]
        errs["vel_v"] += [e[:, 5]]
        out["vehicles"].append(row)
    out["pooled"] = {k: pooled_spectrum(r, 25.0) for k, r in errs.items()}
    return out


def main() -> None:
    """Print the PX4 figures of every flight fixture (``python -m sim.study.fit``)."""
    r = offboard_acceleration_fit()
    r02 = offboard_acceleration_fit(lags_s=[0.2], constant=False)
    rt = offboard_acceleration_fit(taus_s=TAUS)
    print("offboard_acceleration truth, acc-only spans +0.5 s (FACTS: 0.861 / 0.200 s / 0.715):")
    print(f"  response_fit: gain {r.gain:.3f} lag {r.lag_s:.2f} s drag {r.drag_per_s:.3f} /s ")
    print(f"  r2 {r.r2:.3f} n {r.n}; lag fixed 0.2 s, no constant: gain {r02.gain:.3f} ")
    print(f"  drag {r02.drag_per_s:.3f}; delay + first-order lag: gain {rt.gain:.3f} lag ")
    print(f"  {rt.lag_s:.2f} s tau {rt.tau_s:.2f} s drag {rt.drag_per_s:.3f} r2 {rt.r2:.3f}")
    figs = [flight_figures(n) for n in FLIGHTS]
    print("\nResponse fit on truth (formation phase, airborne), acceleration flights")
    print(
        "| flight | sysid | gain | lag s | drag /s | r2 | offset N,E | no constant: drag "
        "(gain, lag) | delay + 1st-order lag: gain, lag, tau, drag, r2 |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for fg in figs:
        for v in fg["vehicles"]:
            if "fit" in v:
                a, b, c = v["fit"], v["fit_nc"], v["fit_tau"]
                print(
                    f"| {fg['name']} | {v['sysid']} | {a.gain:.3f} | {a.lag_s:.2f} | "
                    f"{a.drag_per_s:.3f} | {a.r2:.3f} | {a.offset[0]:+.2f},{a.offset[1]:+.2f} | "
                    f"{b.drag_per_s:.3f} ({b.gain:.3f}, {b.lag_s:.2f}) | {c.gain:.3f}, "
                    f"{c.lag_s:.2f}, {c.tau_s:.2f}, {c.drag_per_s:.3f}, {c.r2:.3f} |"
                )
    print("\nEstimator LPN - truth (formation phase, airborne): RMS (nothing removed) N/E/D, ")
    print("D mean, 1/e time N/E/D, LPN lag; attitude tilt RMS, yaw mean")
    print(
        "| flight | sysid | window s | pos RMS m N/E/D | pos D mean | pos tau s N/E/D | "
        "vel RMS m/s N/E/D | vel tau s N/E/D | lag s | tilt RMS deg | yaw mean deg |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for fg in figs:
        for v in fg["vehicles"]:
            e, at = v["est"], v["att"]
            p3 = "/".join(f"{x.rms:.3f}" for x in e.pos)
            pt = "/".join(f"{x.tau_s:.1f}" for x in e.pos)
            v3 = "/".join(f"{x.rms:.3f}" for x in e.vel)
            vt = "/".join(f"{x.tau_s:.1f}" for x in e.vel)
            print(
                f"| {fg['name']} | {v['sysid']} | {v['window'][0]:.1f}-{v['window'][1]:.1f} | "
                f"{p3} | {e.pos[2].mean:+.3f} | {pt} | {v3} | {vt} | {e.lag_s:+.3f} | "
                f"{at.tilt_rms_deg:.2f} | {at.yaw_mean_deg:+.2f} |"
            )
    print("\nPooled per flight (N and E of the 4 vehicles; D of the 4): corner Hz / 1/e time s")
    print("(corner nan: below the first bin, 1 / half the shortest window: not resolved)")
    print("| flight | pos horiz | pos vert | vel horiz | vel vert |")
    print("|---|---|---|---|---|")
    for fg in figs:
        p = fg["pooled"]
        cells = " | ".join(
            f"{p[k][0]:.3f} / {p[k][1]:.2f}" for k in ("pos_h", "pos_v", "vel_h", "vel_v")
        )
        print(f"| {fg['name']} | {cells} |")
    print("\nClosed loop (ticks.csv, formation phase), commanded acceleration ENU")
    print(
        "| flight | sysid | RMSE after 10 s m | final m | RMSE m | acc mean E/N/U | "
        "acc RMS E/N/U | |acc| mean | |acc| RMS |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for fg in figs:
        for v in fg["vehicles"]:
            c = v["cl"]
            print(
                f"| {fg['name']} | {v['sysid']} | {c.rmse_after_10s_m:.3f} | "
                f"{c.final_err_m:.3f} | {c.rmse_m:.3f} | "
                + "/".join(f"{x:+.2f}" for x in c.acc_mean)
                + " | "
                + "/".join(f"{x:.2f}" for x in c.acc_rms)
                + f" | {c.acc_norm_mean:.2f} | {c.acc_norm_rms:.2f} |"
            )


if __name__ == "__main__":
    main()
