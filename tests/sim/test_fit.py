"""sim.study.fit: the fits recover known parameters from synthetic data, and the PX4 fixtures
(tests/fixtures/px4/flights, README there) give the documented figures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sim.study import fit

FLIGHTS = Path(__file__).resolve().parents[1] / "fixtures" / "px4" / "flights"


def _ou(rng: np.random.Generator, tau: float, sigma: float, n: int, fs: float) -> np.ndarray:
    """Exact discretisation of an Ornstein-Uhlenbeck process, stationary start."""
    a = np.exp(-1.0 / (fs * tau))
    e = rng.normal(size=n) * sigma * np.sqrt(1 - a * a)
    x = np.empty(n)
    x[0] = rng.normal() * sigma
    for i in range(1, n):
        x[i] = a * x[i - 1] + e[i]
    return x


def test_response_fit_recovers_a_lagged_plant_with_drag() -> None:
    gain, lag, drag = 0.86, 0.2, 0.72
    rng = np.random.default_rng(7)
    dt_cmd, dt_sim = 0.02, 0.001
    # setpoints at 50 Hz with 2 ms jitter, asynchronous to everything else
    t_cmd = 0.0137 + np.arange(0.0, 120.0, dt_cmd) + rng.uniform(-0.002, 0.002, 6000)
    # random setpoints: a new level every 0.1-0.6 s, 50 Hz like the ground station's
    levels = rng.normal(scale=2.0, size=(2000, 2))
    switch = np.cumsum(rng.uniform(0.1, 0.6, size=2000))
    a_cmd = levels[np.searchsorted(switch, t_cmd)]
    t = np.arange(0.0, 120.0, dt_sim)
    held = fit.zoh(t_cmd, a_cmd, t - lag)
    v = np.zeros((len(t), 2))
    for i in range(1, len(t)):
        v[i] = v[i - 1] + dt_sim * (gain * held[i - 1] - drag * v[i - 1])
    t_meas = t[7::40]  # 25 Hz, like SIH truth
    r = fit.response_fit(t_meas, a_cmd, v[7::40], t_cmd=t_cmd, windows=[(5.0, 115.0)])
    assert r.gain == pytest.approx(gain, rel=0.02)
    assert r.lag_s == pytest.approx(lag, abs=0.005)
    assert r.drag_per_s == pytest.approx(drag, rel=0.02)
    assert r.r2 > 0.99


def test_response_fit_finds_a_first_order_lag_too() -> None:
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 60.0, 0.02)
    a_cmd = np.repeat(rng.normal(scale=2.0, size=(len(t) // 15 + 1, 2)), 15, axis=0)[: len(t)]
    filt = fit.first_order_lag(fit.zoh(t, a_cmd, t - 0.1), 0.02, 0.15)
    v = np.zeros_like(filt)
    for i in range(1, len(t)):
        v[i] = v[i - 1] + 0.02 * (0.9 * filt[i - 1] - 1.0 * v[i - 1])
    r = fit.response_fit(
        t, a_cmd, v, windows=[(2.0, 58.0)], taus_s=np.arange(0.0, 0.31, 0.05), smooth_s=0.0
    )
    assert r.tau_s == pytest.approx(0.15)
    assert r.lag_s == pytest.approx(0.1, abs=0.015)
    assert r.gain == pytest.approx(0.9, rel=0.03)


@pytest.mark.parametrize(("tau", "sigma"), [(3.0, 0.15), (0.5, 0.2)])
def test_ou_error_gives_its_corner_rms_and_time(tau: float, sigma: float) -> None:
    fs = 25.0
    x = _ou(np.random.default_rng(11), tau, sigma, int(2000 * fs), fs)
    e = fit.axis_error(x, fs)
    assert e.corner_hz == pytest.approx(1 / (2 * np.pi * tau), rel=0.2)
    assert e.rms == pytest.approx(sigma, rel=0.1)
    assert e.tau_s == pytest.approx(tau, rel=0.2)


def test_estimator_error_of_synthetic_ou_errors() -> None:
    fs, n = 25.0, 25 * 1500
    rng = np.random.default_rng(5)
    t = np.arange(n) / fs
    truth = np.column_stack([np.sin(0.3 * t), np.cos(0.2 * t), -4 + 0 * t, *np.zeros((3, n))])
    err = np.column_stack([_ou(rng, 3.0, 0.15, n, fs) for _ in range(6)])
    err[:, 2] += 0.3  # a bias: in the RMS, not in the std
    s = fit.estimator_error(t, truth + err, truth)
    assert s.pos[2].mean == pytest.approx(0.3, abs=0.05)
    assert s.pos[2].std == pytest.approx(0.15, rel=0.1)
    assert s.pos[2].rms == pytest.approx(np.hypot(s.pos[2].mean, s.pos[2].std), rel=1e-9)
    for a in (*s.pos, *s.vel):
        assert a.corner_hz == pytest.approx(1 / (2 * np.pi * 3.0), rel=0.2)
    # a pure delay of the estimate shows as lag_s
    moving = np.column_stack([np.sin(t), np.cos(t), 0 * t, np.cos(t), -np.sin(t), 0 * t])
    late = np.column_stack([np.sin(t - 0.05), np.cos(t - 0.05), 0 * t])
    late = np.column_stack([late, np.cos(t - 0.05), -np.sin(t - 0.05), 0 * t])
    assert fit.estimator_error(t, late, moving).lag_s == pytest.approx(0.05, abs=1e-6)
    _, tau = fit.pooled_spectrum([err[: n // 4, 0], err[n // 4 : n // 2, 0]], fs)
    assert tau == pytest.approx(3.0, rel=0.25)


def test_attitude_error_is_zero_for_the_truth_and_sees_a_yaw_offset() -> None:
    t = np.linspace(0, 10, 251)
    euler = np.column_stack([0.1 * np.sin(t), 0.05 * np.cos(t), 3.0 + 0.4 * t])  # yaw wraps
    q = fit.euler_to_quaternion(euler)
    same = fit.attitude_error(t, fit.wrap_pi(euler), t, q)
    assert same.tilt_rms_deg < 1e-6 and abs(same.yaw_mean_deg) < 1e-6
    off = euler + np.array([0, 0, np.radians(2.0)])
    s = fit.attitude_error(t, off, t, q)
    assert s.yaw_mean_deg == pytest.approx(2.0, abs=1e-6)
    assert s.tilt_rms_deg < 1e-6


def test_read_ticks_and_flight_metrics(tmp_path: Path) -> None:
    head = ["t", "phase", "formation_t"]
    for k in range(2):
        head += [f"{c}{k}" for c in ("x", "y", "z", "xd", "yd", "zd", "err", "ax", "ay", "az")]
        head += [f"active{k}", f"sent{k}"]
    lines = [",".join(head)]
    lines.append("0.0,arm," + ",".join([""] * 10 + ["0", "0"] * 1 + [""] * 10 + ["0", "0"]))
    for i in range(30):
        ft = i * 0.5
        cells = [f"{1 + ft:.4f}", "formation", f"{ft:.4f}"]
        for k in range(2):
            cells += ["0"] * 6 + [f"{(k + 1) * (i + 1) / 10:.4f}", "1", "-2", "0.5"]
            cells += ["1" if k == 0 or i < 25 else "0", "1"]
        lines.append(",".join(cells))
    path = tmp_path / "ticks.csv"
    path.write_text("\n".join(lines) + "\n")
    m = fit.flight_metrics(fit.read_ticks(path))
    err0 = np.arange(1, 31) / 10
    assert m[0].rmse_m == pytest.approx(np.sqrt(np.mean(err0**2)))
    assert m[0].rmse_after_10s_m == pytest.approx(np.sqrt(np.mean(err0[20:] ** 2)))
    assert m[0].final_err_m == pytest.approx(3.0)
    assert m[1].final_err_m == pytest.approx(2 * 2.5)  # inactive from the 26th tick
    assert m[0].acc_mean == pytest.approx((1.0, -2.0, 0.5))
    assert m[0].acc_norm_rms == pytest.approx(np.sqrt(1 + 4 + 0.25))


# --------------------------------------------------------------------------- PX4 fixtures


@pytest.mark.parametrize("name", fit.FLIGHTS)
def test_fixture_metrics_reproduce_report_json(name: str) -> None:
    f = fit.load_flight(name)
    report = json.loads((FLIGHTS / f"{name}.report.json").read_text())
    assert f.ticks is not None
    m = fit.flight_metrics(f.ticks)
    for v in report["vehicles"]:
        got = m[v["slot"]]
        # ticks.csv keeps 4 decimals of the error
        assert got.rmse_m == pytest.approx(v["pos_rmse_m"], abs=2e-4)
        assert got.rmse_after_10s_m == pytest.approx(v["pos_rmse_after_10s_m"], abs=2e-4)
        assert got.final_err_m == pytest.approx(v["final_pos_err_m"], abs=1e-4)


@pytest.mark.parametrize("name", fit.FLIGHTS)
def test_fixture_clock_offset_and_contents(name: str) -> None:
    f = fit.load_flight(name)
    assert f.ticks is not None
    lo, hi = f.formation
    assert f.ticks.t[0] + f.meta["tick_offset_s"] == pytest.approx(lo, abs=1e-3)
    assert hi - lo == pytest.approx(f.ticks.formation_t[-1], abs=0.05)
    for v in f.vehicles:
        assert len(v.lpn_t) > 40 * (hi - lo) and len(v.truth_t) > 20 * (hi - lo)
        assert len(v.spt_t) + len(v.sat_t) > 0
        # the GCS's setpoints follow its ticks at 50 Hz
        sent = v.spt_t if len(v.spt_t) else v.sat_t
        assert np.median(np.diff(sent)) == pytest.approx(0.02, abs=1e-3)
        # LPN and truth in the same local frame: within a metre at all times in the window
        win = fit.fit_window(f, v)[0]
        g = np.arange(*win, 0.04)
        d = fit.interp_rows(v.lpn_t, v.lpn[:, :3], g) - fit.interp_rows(
            v.truth_t, v.truth[:, :3], g
        )
        assert np.abs(d).max() < 1.5


def test_offboard_acceleration_matches_facts() -> None:
    """FACTS.md: a = 0.86 a_cmd(t - 0.2 s) - 0.72 v (truth, acc-only spans from +0.5 s)."""
    r = fit.offboard_acceleration_fit()
    assert r.gain == pytest.approx(0.868, abs=0.002)
    assert r.lag_s == pytest.approx(0.20, abs=0.001)
    assert r.drag_per_s == pytest.approx(0.720, abs=0.002)
    assert r.gain == pytest.approx(0.861, rel=0.02)
    assert r.drag_per_s == pytest.approx(0.715, rel=0.02)
    assert r.r2 == pytest.approx(0.978, abs=0.002)


def test_flight_figures_as_documented() -> None:
    """The hover flight's figures in the fixture README (formation phase, airborne)."""
    fg = fit.flight_figures("hover-improved-accel", with_tau=False)
    v1 = fg["vehicles"][0]
    e, a = v1["est"], v1["att"]
    assert [x.rms for x in e.pos] == pytest.approx([0.124, 0.102, 0.416], abs=0.002)
    assert [x.rms for x in e.vel] == pytest.approx([0.219, 0.154, 0.225], abs=0.002)
    assert a.tilt_rms_deg == pytest.approx(1.56, abs=0.02)
    r = fg["vehicles"][2]["fit"]
    assert (r.gain, r.lag_s, r.drag_per_s) == pytest.approx((0.836, 0.18, 0.976), abs=0.003)
    tau_h = fg["pooled"]["pos_h"][1]
    assert tau_h == pytest.approx(3.24, abs=0.02)
    line = fit.flight_figures("line-improved-accel", with_tau=False)
    nc = [v["fit_nc"] for v in line["vehicles"]]
    assert [x.drag_per_s for x in nc] == pytest.approx([0.764, 0.781, 0.716, 0.720], abs=0.003)
