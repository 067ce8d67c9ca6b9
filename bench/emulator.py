"""Emulator benchmark: ``python bench/emulator.py`` (from the repository root) prints its figures.

Every figure is measured on the real thing: a ``python -m sim serve`` process (one process, one
thread, so one core) sending its streams over UDP to a ground-station socket on 127.0.0.1 that
this script holds open (and does not read: the kernel drops what overflows, as a slow GCS would).

* vehicles sustained in real time (``--speed 1``: emulator time keeps up with the wall clock
  within 2 % over 8 s), with PX4's default streams, and with the streams trimmed by
  SET_MESSAGE_INTERVAL to HEARTBEAT + LOCAL_POSITION_NED + ATTITUDE at 50 Hz as a GCS does;
* the real-time factor of 8 vehicles with default streams at ``--speed max``;
* the CPU share of one core the emulator takes for the cube mission (8 vehicles, ``--speed 1``,
  default streams) without PX4 SITL's GCS link and with it (to a second socket held open here),
  at PX4's normal-mode rates and with SITL's 50 Hz raises;
* memory per vehicle: resident set of a 201-vehicle process minus a 1-vehicle one, per vehicle.
"""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mav

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MAX_VEHICLES = 254  # MAVLink system ids 1..254 (255 is the ground station's)
GCS_PORT, VEHICLE_PORT = 34540, 34580
QGC_PORT, GCS_LINK_PORT = 34550, 34570  # where the GCS link sends, what it binds
CUBE = os.path.join(ROOT, "missions", "cube.toml")
TRIMMED_US = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: 1_000_000,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 20_000,
    mav.MAVLINK_MSG_ID_ATTITUDE: 20_000,
}
STOPPED = re.compile(r"stopped at t=([\d.]+) s after ([\d.]+) s wall")


def _gcs_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", GCS_PORT))
    return s


def _start(
    n: int | str, speed: str, duration: float, ideal: bool = False, gcs_link: str | None = None
) -> subprocess.Popen[str]:
    """``n`` vehicles, or the vehicles of the mission file ``n``; the GCS link (to ``QGC_PORT``)
    only with ``gcs_link``, the name of its stream set (``px4.GCS_LINK_STREAM_SETS``)."""
    who = ["--mission", n] if isinstance(n, str) else ["--vehicles", str(n)]
    link = ["--gcs-link-port", str(QGC_PORT), "--gcs-link-local-port", str(GCS_LINK_PORT)]
    link += ["--gcs-link-rates", str(gcs_link)]
    args = [
        sys.executable,
        "-m",
        "sim",
        "serve",
        "--exit-with-parent",
        *who,
        "--speed",
        speed,
        "--duration",
        str(duration),
        "--local-port",
        str(VEHICLE_PORT),
        "--remote-port",
        str(GCS_PORT),
        "--remote-port-max",
        str(GCS_PORT),
        *(["--ideal"] if ideal else []),
        *(link if gcs_link is not None else ["--no-gcs-link"]),
    ]
    proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    proc.stdout.readline()  # the ready line
    return proc


def _trim(gcs: socket.socket, n: int) -> None:
    """What a formation GCS does at connection: every stream off but the three it needs."""
    packer = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    every = [
        getattr(mav, f"MAVLINK_MSG_ID_{name}")
        for name in (
            "ATTITUDE",
            "ATTITUDE_QUATERNION",
            "GLOBAL_POSITION_INT",
            "HIGHRES_IMU",
            "LOCAL_POSITION_NED",
            "ODOMETRY",
            "ALTITUDE",
            "ATTITUDE_TARGET",
            "POSITION_TARGET_LOCAL_NED",
            "SERVO_OUTPUT_RAW",
            "TIMESYNC",
            "VFR_HUD",
            "GPS_RAW_INT",
            "SYS_STATUS",
            "EXTENDED_SYS_STATE",
            "ESTIMATOR_STATUS",
            "MISSION_CURRENT",
            "PING",
            "SCALED_PRESSURE",
            "SYSTEM_TIME",
            "BATTERY_STATUS",
            "HOME_POSITION",
            "VIBRATION",
        )
    ]
    for i in range(n):
        for msgid in every:
            interval = TRIMMED_US.get(msgid, -1)
            cmd = mav.MAVLink_command_long_message(
                i + 1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msgid, interval, 0, 0, 0, 0, 0
            )
            gcs.sendto(cmd.pack(packer), ("127.0.0.1", VEHICLE_PORT + i))


def speed_factor(n: int, speed: str, duration: float, trimmed: bool, ideal: bool = False) -> float:
    """Emulator seconds per wall second of ``serve`` with ``n`` vehicles (``ideal``: the
    idealised vehicle, the truth as its estimate)."""
    gcs = _gcs_socket()
    try:
        proc = _start(n, speed, duration, ideal)
        if trimmed:
            _trim(gcs, n)
        out, _ = proc.communicate(timeout=duration * 20 + 60)
    finally:
        gcs.close()
    match = STOPPED.search(out)
    assert match, out
    return float(match.group(1)) / float(match.group(2))


def max_realtime_vehicles(trimmed: bool, start: int) -> int:
    """Largest n (doubling, then bisecting to ~5 %) that keeps real time at --speed 1."""

    def ok(n: int) -> bool:
        return speed_factor(n, "1", 8.0, trimmed) >= 0.98

    lo, hi = 0, start
    while ok(hi):
        if hi == MAX_VEHICLES:
            return hi
        lo, hi = hi, min(hi * 2, MAX_VEHICLES)
    while hi - lo > max(1, lo // 20):
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rpartition(")")[2].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def cpu_share(gcs_link: str | None, seconds: float = 20.0) -> float:
    """Share of one core ``sim serve`` takes serving the cube mission in real time, from its
    banner on (the start-up's compilation excluded)."""
    gcs, qgc = _gcs_socket(), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    qgc.bind(("127.0.0.1", QGC_PORT))
    try:
        proc = _start(CUBE, "1", seconds + 30.0, gcs_link=gcs_link)
        start, cpu = time.monotonic(), _cpu_s(proc.pid)
        time.sleep(seconds)  # a benchmark: the figure is the CPU over this wall time
        share = (_cpu_s(proc.pid) - cpu) / (time.monotonic() - start)
        proc.terminate()
        proc.communicate(timeout=30)
    finally:
        gcs.close()
        qgc.close()
    return share


def rss_kib(n: int) -> int:
    gcs = _gcs_socket()
    try:
        proc = _start(n, "1", 30.0)
        time.sleep(2.0)  # let it run a couple of seconds of streams before reading its RSS
        with open(f"/proc/{proc.pid}/status") as f:
            rss = next(int(line.split()[1]) for line in f if line.startswith("VmRSS"))
        proc.terminate()
        proc.communicate(timeout=30)
    finally:
        gcs.close()
    return rss


def main() -> None:
    print("emulator benchmark: python -m sim serve, one process / one core, UDP to 127.0.0.1")
    n_default = max_realtime_vehicles(False, 16)
    print(f"vehicles in real time, PX4 default streams:              {n_default}")
    n_trim = max_realtime_vehicles(True, 64)
    print(f"vehicles in real time, HEARTBEAT + LPN + ATTITUDE 50 Hz: {n_trim}")
    factor = speed_factor(8, "max", 30.0, False)
    ideal = speed_factor(8, "max", 30.0, False, ideal=True)
    print(
        f"real-time factor, 8 vehicles, default streams, --speed max: {factor:.1f}x "
        f"(--ideal, the same run: {ideal:.1f}x)"
    )
    without, normal, sitl = cpu_share(None), cpu_share("normal"), cpu_share("sitl")
    print(
        f"CPU of one core, cube (8 vehicles) in real time: {100 * without:.0f} % without the GCS "
        f"link, {100 * normal:.0f} % with it (normal mode, the default), {100 * sitl:.0f} % with "
        "SITL's 50 Hz raises"
    )
    per_vehicle = (rss_kib(201) - rss_kib(1)) / 200
    print(f"memory per vehicle (RSS):                                {per_vehicle:.0f} KiB")


if __name__ == "__main__":
    main()
