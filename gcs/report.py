"""What a flight leaves behind: a CSV per tick, the JSON report, and the live terminal status.

The CSV and the metrics are written as the flight goes (the CSV is flushed every second), so an
error or Ctrl-C never loses what was already recorded. Errors are measured in the shared ENU
frame against the law's desired positions; the formation clock starts at 0 when the formation
phase starts, as in the offline study, so RMSEs compare one to one.
"""

from __future__ import annotations

import csv
import json
import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from rich.table import Table

from gcs import csvcells
from gcs.core.metrics import AFTER_S, FINAL_WINDOW_S
from gcs.fleet import Fleet
from gcs.sequence import Phase, Tick


@dataclass
class _PhaseLog:
    """One phase's ticks: how late each started, how many deadlines it skipped (a tick that
    ended more than a period late), (GCS time, vehicle time) at its first tick with a vehicle
    time and at its last."""

    jitter_ms: list[float]
    first: tuple[float, float]
    last: tuple[float, float]
    skipped: int = 0


class Recorder:
    """Per-tick CSV, formation-error metrics and tick jitter of one flight."""

    def __init__(
        self, log_dir: Path | None, mission: str, command: str, rate_hz: float, fleet: Fleet
    ) -> None:
        self.mission, self.command, self.rate_hz, self.fleet = mission, command, rate_hz, fleet
        n = fleet.n
        self.sq = np.zeros(n)
        self.count = np.zeros(n)
        self.sq_after = np.zeros(n)
        self.count_after = np.zeros(n)
        self.final = np.full(n, math.nan)
        self._last: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        self.error = np.full(n, math.nan)
        self.ticks_sent = np.zeros(n, dtype=int)
        self.jitter_ms: list[float] = []
        self.skipped_ticks = 0  # deadlines the schedule skipped, the first tick's included
        self._phases: dict[str, _PhaseLog] = {}
        self._phase: _PhaseLog | None = None  # the last recorded tick's
        self._csv_file: IO[str] | None = None
        self._csv: Any = None
        self._last_flush = -math.inf
        if log_dir is not None:
            log_dir.mkdir(parents=True, exist_ok=True)
            self._csv_file = (log_dir / "ticks.csv").open("w", newline="")
            self._csv = csv.writer(self._csv_file)
            cols = ["t", "phase", "formation_t"]
            for k in range(n):
                cols += [
                    f"{name}{k}"
                    for name in ("x", "y", "z", "xd", "yd", "zd", "err", "ax", "ay", "az")
                ]
                cols += [f"active{k}", f"sent{k}"]
            self._csv.writerow(cols)
            csvcells.warm_up()  # compiled now, not at the first tick
        # One tick's vehicle columns, 12 numbers a vehicle (3,048 at 254), written by
        # gcs.csvcells: digit for digit this %-format, which takes over for values too large
        # for it; NaN and infinities are empty cells, as _fmt writes them.
        self._decimals = np.tile(np.array([4] * 10 + [0, 0], dtype=np.int64), n)
        self._row_format = ",".join(f"%.{d}f" for d in self._decimals.tolist())

    def record(self, tick: Tick, jitter_ms: float, vehicle_s: float = math.nan) -> None:
        """One control tick: metrics during the formation phase, and a CSV row; ``vehicle_s``,
        the newest vehicle time (gcs.clock), gives each phase the vehicles' clock rate."""
        if self.jitter_ms:  # the first tick has no deadline before it
            times = (tick.now, vehicle_s)
            log = self._phases.setdefault(tick.phase.value, _PhaseLog([], times, times))
            self._phase = log
            log.jitter_ms.append(jitter_ms)
            log.last = times
            if math.isnan(log.first[1]):  # no vehicle time yet (no state came in)
                log.first = times
        self.jitter_ms.append(jitter_ms)
        self.ticks_sent += tick.sent
        n = self.fleet.n
        err = np.full(n, math.nan)
        if tick.target is not None:
            err = np.linalg.norm(tick.p - tick.target, axis=0)
            self.error = err
        if (
            tick.phase == Phase.FORMATION
            and tick.formation_t is not None
            and tick.target is not None
        ):
            ok = tick.active & np.isfinite(err)
            e2 = np.where(ok, err, 0.0) ** 2
            self.sq += e2
            self.count += ok
            if tick.formation_t >= AFTER_S:
                self.sq_after += e2
                self.count_after += ok
            self.final = np.where(ok, err, self.final)
            self._last.append((tick.formation_t, tick.p - tick.target, ok))
            while self._last and self._last[0][0] < tick.formation_t - FINAL_WINDOW_S:
                self._last.popleft()
        if self._csv is None or self._csv_file is None:
            return
        target = tick.target if tick.target is not None else np.full((3, n), math.nan)
        accel = tick.accel if tick.accel is not None else np.full((3, n), math.nan)
        cells = np.vstack([tick.p, target, err, accel, tick.active, tick.sent]).T
        vehicles = csvcells.cells(cells.ravel(), self._decimals)
        if vehicles is None:
            vehicles = self._row_format % tuple(cells.ravel().tolist())
            vehicles = vehicles.replace("-inf", "").replace("inf", "").replace("nan", "")
        head = f"{tick.now:.4f},{tick.phase.value},{_fmt(tick.formation_t)}"
        self._csv_file.write(f"{head},{vehicles}\r\n" if n else f"{head}\r\n")
        if tick.now - self._last_flush >= 1.0:
            self._last_flush = tick.now
            self._csv_file.flush()

    def skipped(self, deadlines: int) -> None:
        """The last recorded tick ended ``deadlines`` whole periods late: the schedule skips
        them (gcs.station), and they are counted against that tick's phase (a first tick has
        none: only in the flight's total)."""
        self.skipped_ticks += deadlines
        if self._phase is not None:
            self._phase.skipped += deadlines

    def settled(self) -> np.ndarray:
        """(N,) norm of each vehicle's mean error vector over the last FINAL_WINDOW_S."""
        total = np.zeros((3, self.fleet.n))
        count = np.zeros(self.fleet.n)
        for _, e, ok in self._last:
            total += np.where(ok, np.nan_to_num(e), 0.0)
            count += ok
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(count > 0, np.linalg.norm(total / count, axis=0), np.nan)

    def summary(self) -> dict[str, Any]:
        """The JSON report."""
        settled = self.settled()
        vehicles = []
        for k, vehicle in enumerate(self.fleet.slots):
            vehicles.append(
                {
                    "sysid": vehicle.sysid if vehicle is not None else None,
                    "slot": k,
                    "pos_rmse_m": _rmse(self.sq[k], self.count[k]),
                    "pos_rmse_after_10s_m": _rmse(self.sq_after[k], self.count_after[k]),
                    "final_pos_err_m": _num(self.final[k]),
                    "final_mean_pos_err_m": _num(settled[k]),
                    "ticks_sent": int(self.ticks_sent[k]),
                    "stale_events": vehicle.stale_events if vehicle is not None else 0,
                }
            )
        phases = {}
        for name, log in self._phases.items():
            (t0, v0), (t1, v1) = log.first, log.last
            rate = (v1 - v0) / (t1 - t0) if t1 > t0 and math.isfinite(v1 - v0) else math.nan
            phases[name] = {
                "ticks": len(log.jitter_ms),
                "tick_jitter_ms": _spread(log.jitter_ms),
                "skipped_ticks": log.skipped,
                "vehicle_time_rate": _num(rate),
            }
        return {
            "mission": self.mission,
            "command": self.command,
            "rate_hz": self.rate_hz,
            "vehicles": vehicles,
            # The first tick has no deadline before it; the rest measure the schedule.
            "tick_jitter_ms": _spread(self.jitter_ms[1:]),
            # Per phase; vehicle_time_rate: the vehicles' clock against the station's (1.0 on
            # real vehicles; under 1, an emulator or SITL that fell behind real time).
            "phases": phases,
        }

    def write(self, path: Path, extra: dict[str, Any]) -> dict[str, Any]:
        report = self.summary() | extra
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(report, indent=2) + "\n")
        return report

    def close(self) -> None:
        if self._csv_file is not None:
            self._csv_file.close()
            self._csv_file = None
            self._csv = None


def _spread(jitter_ms: list[float]) -> dict[str, float]:
    """p50, p99 and max of how late ticks started (0 for none)."""
    jit = np.abs(np.array(jitter_ms or [0.0]))
    return {
        "p50": float(np.percentile(jit, 50)),
        "p99": float(np.percentile(jit, 99)),
        "max": float(jit.max()),
    }


def status_table(fleet: Fleet, recorder: Recorder, phase: str, now: float) -> Table:
    """Live status: per vehicle mode, arming, landed state, formation error, link age."""
    table = Table(title=f"{recorder.mission}: {phase}", expand=False)
    for col in ("slot", "sysid", "mode", "armed", "landed", "error m", "link age s", "note"):
        table.add_column(col)
    for k, vehicle in enumerate(fleet.slots):
        if vehicle is None:
            table.add_row(str(k), "-", "waiting", "", "", "", "", "")
            continue
        note = "released" if vehicle.released else ("stale" if vehicle.stale else "")
        age = vehicle.link_age(now)
        table.add_row(
            str(k),
            str(vehicle.sysid),
            vehicle.mode,
            "yes" if vehicle.armed else "no",
            vehicle.landed_state.name if vehicle.landed_state is not None else "?",
            "" if math.isnan(recorder.error[k]) else f"{recorder.error[k]:.3f}",
            "-" if math.isinf(age) else f"{age:.2f}",
            note,
        )
    return table


def report_table(report: dict[str, Any]) -> Table:
    """The JSON report as a table: one row per vehicle (and the offline study's RMSE beside the
    flight's, when the demo added it)."""
    jit = report["tick_jitter_ms"]
    table = Table(
        title=f"{report['mission']} ({report['command']}, {report['rate_hz']:g} Hz): "
        f"{report.get('outcome', '?')}; tick jitter p50 {jit['p50']:.1f} / p99 {jit['p99']:.1f} ms"
    )
    keys = ["pos_rmse_m", "pos_rmse_after_10s_m", "final_pos_err_m", "final_mean_pos_err_m"]
    heads = ["RMSE m", "after 10 s m", "final m", "1 s mean m"]
    study = "study" in report
    if study:
        keys.insert(1, "study_pos_rmse_m")
        heads[1:1] = ["study RMSE m", "/ study"]
    for col in ("slot", "sysid", *heads, "ticks", "stale"):
        table.add_column(col, justify="right")
    for v in report["vehicles"]:
        cells = ["-" if v.get(key) is None else f"{v[key]:.3f}" for key in keys]
        if study:
            ours, ref = v["pos_rmse_m"], v.get("study_pos_rmse_m")
            cells.insert(2, f"{ours / ref:.2f}" if ours is not None and ref else "-")
        table.add_row(
            str(v["slot"]), str(v["sysid"]), *cells, str(v["ticks_sent"]), str(v["stale_events"])
        )
    return table


def _rmse(sq: float, count: float) -> float | None:
    return float(math.sqrt(sq / count)) if count else None


def _num(x: float) -> float | None:
    return None if math.isnan(x) else float(x)


def _fmt(x: float | None) -> str:
    return "" if x is None or not math.isfinite(x) else f"{x:.4f}"
