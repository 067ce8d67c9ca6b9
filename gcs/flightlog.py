"""A flight's log directory read back: the station's ticks (``ticks.csv``), its report
(``report.json``), the mission it flew (``mission.toml``) and the traffic of ``flight.tlog``.

Any of them may be missing: a tlog alone (a flight of another ground station, QGroundControl's
own log) still gives each vehicle's path in its own local frame and the link's health. Positions
are the shared ENU frame of the station where the ticks hold them (docs/gcs.md, "Frames").
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.bundled import missions_dir
from gcs.core import frames
from gcs.core.mission import Mission, MissionError, load_mission
from gcs.mavlink import px4
from gcs.mavlink.codec import read_tlog
from gcs.mavlink.urls import LinkError

TICKS, REPORT, MISSION, TLOG = "ticks.csv", "report.json", "mission.toml", "flight.tlog"
# The messages a vehicle's state comes from (the station's staleness watches these).
STATE_MESSAGES = frozenset({"LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION"})
SETPOINT_MESSAGES = frozenset({"SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET"})


class FlightLogError(Exception):
    """A log directory that cannot be read: the message names the file and what is wrong."""


@dataclass
class Ticks:
    """``ticks.csv``: one row per control tick; arrays (T, 3, N) or (T, N)."""

    t: np.ndarray
    phase: np.ndarray  # (T,) the sequence's phase names
    formation_t: np.ndarray  # NaN outside the formation phase
    p: np.ndarray  # shared ENU frame
    target: np.ndarray  # the law's desired positions
    err: np.ndarray
    accel: np.ndarray  # commanded acceleration, ENU
    active: np.ndarray

    @property
    def n(self) -> int:
        return int(self.p.shape[2])

    def phases(self) -> list[tuple[str, float, float]]:
        """(phase, start, end) spans in order."""
        out: list[tuple[str, float, float]] = []
        for k, name in enumerate(self.phase):
            if out and out[-1][0] == name:
                out[-1] = (name, out[-1][1], float(self.t[k]))
            else:
                out.append((str(name), float(self.t[k]), float(self.t[k])))
        return out


@dataclass
class Traffic:
    """What ``flight.tlog`` says, per vehicle (by system id), times in seconds from its first
    record."""

    start: float  # Unix seconds of the first record
    received: dict[int, np.ndarray] = field(default_factory=dict)  # every message's arrival
    state: dict[int, np.ndarray] = field(default_factory=dict)  # state messages' arrival
    sent: dict[int, np.ndarray] = field(default_factory=dict)  # setpoints sent to the vehicle
    local: dict[int, np.ndarray] = field(default_factory=dict)  # (T, 4): t, ENU x, y, z
    modes: dict[int, list[tuple[float, str]]] = field(default_factory=dict)  # mode changes

    @property
    def sysids(self) -> list[int]:
        return sorted(self.received)


@dataclass
class FlightLog:
    """One flight's logs; ``None`` for what its directory does not hold."""

    directory: Path
    ticks: Ticks | None
    report: dict[str, Any] | None
    mission: Mission | None
    traffic: Traffic | None

    @property
    def name(self) -> str:
        if self.report is not None:
            return f"{self.report['mission']} ({self.report['command']})"
        return self.mission.name if self.mission is not None else self.directory.name

    def labels(self) -> list[str]:
        """One per formation slot of the ticks: the vehicle's system id where the report says."""
        assert self.ticks is not None
        sysids = [v.get("sysid") for v in (self.report or {}).get("vehicles", [])]
        if len(sysids) != self.ticks.n:
            return [f"slot {k}" for k in range(self.ticks.n)]
        return [f"UAV {s}" if s is not None else f"slot {k}" for k, s in enumerate(sysids)]


def load(directory: Path, mission: Path | None = None) -> FlightLog:
    """Read what ``directory`` holds. The mission is ``mission`` if given, else the copy the
    station left there, else the shipped mission the report names (edges and range for the
    formation snapshots)."""
    if not directory.is_dir():
        raise FlightLogError(f"{directory}: not a directory")
    ticks = read_ticks(directory / TICKS) if (directory / TICKS).exists() else None
    report = _read_report(directory / REPORT) if (directory / REPORT).exists() else None
    traffic = read_traffic(directory / TLOG) if (directory / TLOG).exists() else None
    if ticks is None and traffic is None:
        raise FlightLogError(f"{directory}: neither {TICKS} nor {TLOG} (not a flight's logs?)")
    return FlightLog(directory, ticks, report, _mission(directory, mission, report), traffic)


def _mission(directory: Path, given: Path | None, report: dict[str, Any] | None) -> Mission | None:
    if given is not None:
        try:
            return load_mission(given, study=False)
        except MissionError as exc:
            raise FlightLogError(str(exc)) from None
    candidates = [directory / MISSION]
    if report is not None:
        candidates.append(missions_dir() / f"{report['mission']}.toml")
    for path in candidates:
        if path.exists():
            try:
                return load_mission(path, study=False)
            except MissionError:
                continue  # a snapshot without edges is still a figure
    return None


def _read_report(path: Path) -> dict[str, Any]:
    try:
        report = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise FlightLogError(f"{path}: not a readable JSON report ({exc})") from None
    if not isinstance(report, dict) or not {"mission", "command"} <= report.keys():
        raise FlightLogError(f"{path}: expected the station's report (mission, command, ...)")
    return report


def read_ticks(path: Path) -> Ticks:
    """``ticks.csv`` as :class:`Ticks` (the columns :class:`gcs.report.Recorder` writes)."""
    try:
        with path.open(newline="") as f:
            rows = list(csv.reader(f))
    except OSError as exc:
        raise FlightLogError(f"{path}: cannot read ({exc.strerror})") from None
    if not rows or rows[0][:3] != ["t", "phase", "formation_t"]:
        raise FlightLogError(f"{path}: expected the header t, phase, formation_t, x0, ...")
    header, body = rows[0], [r for r in rows[1:] if len(r) == len(rows[0])]
    n = sum(1 for name in header if name.startswith("active"))
    if not body or n == 0:
        raise FlightLogError(f"{path}: no complete tick rows")
    col = {name: k for k, name in enumerate(header)}
    num = np.array([[_float(x) for x in r] for r in body])  # phase column becomes NaN

    def per_vehicle(*names: str) -> np.ndarray:
        idx = [[col[f"{name}{k}"] for k in range(n)] for name in names]
        return num[:, idx] if len(names) > 1 else num[:, idx[0]]

    return Ticks(
        t=num[:, 0],
        phase=np.array([r[1] for r in body]),
        formation_t=num[:, 2],
        p=per_vehicle("x", "y", "z"),
        target=per_vehicle("xd", "yd", "zd"),
        err=per_vehicle("err"),
        accel=per_vehicle("ax", "ay", "az"),
        active=per_vehicle("active") > 0,
    )


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.nan


def read_traffic(path: Path) -> Traffic:
    """Per vehicle from a tlog: arrivals, state arrivals, setpoints sent to it, its local
    position (its own frame, ENU) and its mode changes. Vehicles are the systems that send an
    autopilot's HEARTBEAT; everything else in the file is a ground station's."""
    received: dict[int, list[float]] = defaultdict(list)
    state: dict[int, list[float]] = defaultdict(list)
    sent: dict[int, list[float]] = defaultdict(list)
    local: dict[int, list[tuple[float, float, float, float]]] = defaultdict(list)  # NED
    modes: dict[int, list[tuple[float, str]]] = defaultdict(list)
    vehicles: set[int] = set()
    start: float | None = None
    try:
        for stamp, msg in read_tlog(path):
            start = stamp if start is None else start
            t, kind, src = stamp - start, msg.get_type(), msg.get_srcSystem()
            if kind == "HEARTBEAT" and px4.is_autopilot_heartbeat(msg):
                vehicles.add(src)
                mode = px4.mode_name(msg.custom_mode)
                if not modes[src] or modes[src][-1][1] != mode:
                    modes[src].append((t, mode))
            if kind in SETPOINT_MESSAGES:
                sent[msg.target_system].append(t)
            elif src in vehicles or kind in STATE_MESSAGES:
                received[src].append(t)
                if kind in STATE_MESSAGES:
                    state[src].append(t)
                if kind == "LOCAL_POSITION_NED":
                    local[src].append((t, msg.x, msg.y, msg.z))
    except LinkError as exc:
        raise FlightLogError(str(exc)) from None
    if start is None:
        raise FlightLogError(f"{path}: no MAVLink messages")
    keep = sorted(vehicles or received)
    return Traffic(
        start=start,
        received={s: np.array(received[s]) for s in keep},
        state={s: np.array(state[s]) for s in keep},
        sent={s: np.array(sent[s]) for s in keep},
        local={s: _enu(np.array(local[s]).reshape(-1, 4)) for s in keep},
        modes={s: modes[s] for s in keep},
    )


def _enu(rows: np.ndarray) -> np.ndarray:
    """(T, 4) rows t, x, y, z from NED to ENU."""
    return np.column_stack([rows[:, 0], frames.enu_ned(rows[:, 1:])])
