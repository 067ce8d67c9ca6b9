"""Test harness: a real ``python -m sim serve`` process and a real UDP ground station.

The ground station binds the port the emulator sends to, records every message with the
emulator time it carries (the latest ATTITUDE ``time_boot_ms``), and offers ``until`` to await a
condition with a timeout instead of sleeping.
"""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mav
from waiting import until_changed

from gcs.mavlink.codec import PeerCodec

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


# High-rate streams the tests only count: recognised from the MAVLink 2 header without a full
# decode, so the test process keeps up with the emulator at --speed > 1 on a loaded machine.
SKIM = {
    getattr(mav, f"MAVLINK_MSG_ID_{name}"): name
    for name in (
        "ATTITUDE",
        "ATTITUDE_QUATERNION",
        "GLOBAL_POSITION_INT",
        "HIGHRES_IMU",
        "ODOMETRY",
        "ALTITUDE",
        "ATTITUDE_TARGET",
        "POSITION_TARGET_LOCAL_NED",
        "SERVO_OUTPUT_RAW",
        "VFR_HUD",
        "GPS_RAW_INT",
    )
}


@dataclass(frozen=True)
class Skimmed:
    """A counted message: its type, sender and (ATTITUDE only) time_boot_ms."""

    kind: str
    sysid: int
    time_boot_ms: int

    def get_type(self) -> str:
        return self.kind

    def get_srcSystem(self) -> int:  # pymavlink's name
        return self.sysid


@dataclass
class Received:
    t: float  # emulator time (s) when it arrived
    msg: Any


@dataclass
class GroundStation(asyncio.DatagramProtocol):
    """A UDP ground station speaking as system 255 / component 190 (like the captures' GCS)."""

    sysid: int = 255
    compid: int = 190
    log: list[Received] = field(default_factory=list)
    by_type: dict[str, list[Received]] = field(default_factory=dict)
    clock: float = -1.0  # emulator time of the newest timestamped message
    malformed: int = 0
    keep_raw: bool = False  # also keep every datagram as received, in ``raw``
    raw: list[bytes] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._packer = PeerCodec(self.sysid, self.compid)
        self._changed = asyncio.Event()
        self.transport: asyncio.DatagramTransport | None = None
        self.remote: tuple[str, int] | None = None
        self.last_addr: tuple[str, int] | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def sign_with(self, key: bytes | None) -> None:
        """Sign what this ground station sends from now on with ``key`` (None: unsigned)."""
        self._packer = PeerCodec(self.sysid, self.compid, key)

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.last_addr = addr
        if self.keep_raw:
            self.raw.append(data)
        if len(data) >= 14 and data[0] == 0xFD:
            kind = SKIM.get(int.from_bytes(data[7:10], "little"))
            if kind is not None:
                boot_ms = int.from_bytes(data[10:14], "little")  # first field of ATTITUDE
                if kind == "ATTITUDE":
                    self.clock = boot_ms / 1000.0
                r = Received(self.clock, Skimmed(kind, data[5], boot_ms))
                self.log.append(r)
                self.by_type.setdefault(kind, []).append(r)
                self._changed.set()
                return
        parser = mav.MAVLink(None)  # one packet per datagram: no state carried over
        parser.robust_parsing = True
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == "BAD_DATA":
                self.malformed += 1
                continue
            kind = msg.get_type()
            if kind == "ATTITUDE":
                self.clock = msg.time_boot_ms / 1000.0
            r = Received(self.clock, msg)
            self.log.append(r)
            self.by_type.setdefault(kind, []).append(r)
        self._changed.set()

    def send(self, msg: Any, to: tuple[str, int] | None = None) -> None:
        assert self.transport is not None
        self.transport.sendto(self._packer.encode(msg), to or self.remote)

    def send_raw(self, data: bytes, to: tuple[str, int] | None = None) -> None:
        assert self.transport is not None
        self.transport.sendto(data, to or self.remote)

    async def until(self, cond: Callable[[], Any], timeout: float, what: str = "") -> Any:
        """Await ``cond()`` truthy, re-checked on every datagram; fail after ``timeout`` s."""
        return await until_changed(cond, self._changed, timeout, what)

    async def until_time(self, t: float, speed: float, what: str = "") -> None:
        """Await emulator time ``t`` (wall timeout from the speed plus slack)."""
        await self.until(
            lambda: self.clock >= t,
            max(t - self.clock, 0) / speed + 10.0,
            what or f"emulator time {t:.2f}",
        )

    def of_type(self, kind: str, since: float = -1.0) -> list[Received]:
        return [r for r in self.by_type.get(kind, []) if r.t >= since]


async def open_gcs(port: int, remote_port: int) -> GroundStation:
    """A ground station on 127.0.0.1:``port`` talking to the emulator at ``remote_port``. Its
    receive buffer is large so a busy test machine does not drop the few datagrams compared."""
    loop = asyncio.get_running_loop()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    sock.bind(("127.0.0.1", port))
    _, gcs = await loop.create_datagram_endpoint(GroundStation, sock=sock)
    gcs.remote = ("127.0.0.1", remote_port)
    return gcs


class Emulator:
    """``python -m sim serve`` as a child process (started with :meth:`start`)."""

    def __init__(self, *args: str) -> None:
        self.args = [sys.executable, "-m", "sim", "serve", "--exit-with-parent", *args]
        self.proc: asyncio.subprocess.Process | None = None
        self.banner = ""

    async def start(self, timeout: float = 60.0) -> None:
        # stderr to a file: a pipe nobody drains during the run could fill and block the child.
        self._stderr = tempfile.TemporaryFile()  # noqa: SIM115 - closed in stop()
        self.proc = await asyncio.create_subprocess_exec(
            *self.args, cwd=ROOT, stdout=asyncio.subprocess.PIPE, stderr=self._stderr
        )
        assert self.proc.stdout is not None
        line = await asyncio.wait_for(self.proc.stdout.readline(), timeout)
        self.banner = line.decode()
        if not self.banner.startswith("sim serve:"):
            raise AssertionError(f"emulator did not start: {self.banner!r} {self._err()}")

    @classmethod
    def at(cls, base: int, speed: float, *extra: str, vehicles: int = 1) -> Emulator:
        """Vehicles binding ``base + 1 + i``, all talking to a ground station on ``base``."""
        return cls(
            "--vehicles",
            str(vehicles),
            "--speed",
            str(speed),
            "--local-port",
            str(base + 1),
            "--remote-port",
            str(base),
            "--remote-port-max",
            str(base),
            *extra,
        )

    @classmethod
    def shared(cls, port: int, gcs_port: int, speed: float, *extra: str, vehicles: int) -> Emulator:
        """``vehicles`` behind one socket on ``port``, talking to a ground station on
        ``gcs_port`` (as behind a MAVLink router)."""
        return cls(
            "--vehicles",
            str(vehicles),
            "--speed",
            str(speed),
            "--shared-port",
            str(port),
            "--shared-remote",
            f"127.0.0.1:{gcs_port}",
            *extra,
        )

    def _err(self) -> str:
        self._stderr.seek(0)
        return self._stderr.read().decode(errors="replace")

    async def stop(self, timeout: float = 10.0) -> tuple[int, str, str]:
        """SIGTERM, then the exit code and the rest of stdout / stderr."""
        assert self.proc is not None
        if self.proc.returncode is None:
            self.proc.send_signal(signal.SIGTERM)
        out, _ = await asyncio.wait_for(self.proc.communicate(), timeout)
        err = self._err()
        self._stderr.close()
        return self.proc.returncode or 0, out.decode(), err


def message(kind: str, fields: dict[str, Any]) -> Any:
    """A pymavlink message from a capture's decoded fields (strings back to bytes)."""
    cls = getattr(mav, f"MAVLink_{kind.lower()}_message")
    args = {k: (v.encode() if isinstance(v, str) else v) for k, v in fields.items()}
    return cls(**{k: args[k] for k in cls.fieldnames})


def heartbeat_states(gcs: GroundStation, sysid: int = 1) -> list[tuple[int, int, int]]:
    """HEARTBEAT (base_mode, custom_mode, system_status), consecutive duplicates removed."""
    out: list[tuple[int, int, int]] = []
    for r in gcs.of_type("HEARTBEAT"):
        if r.msg.get_srcSystem() != sysid:
            continue
        s = (r.msg.base_mode, r.msg.custom_mode, r.msg.system_status)
        if not out or out[-1] != s:
            out.append(s)
    return out


def dedup(values: list[Any]) -> list[Any]:
    out: list[Any] = []
    for v in values:
        if not out or out[-1] != v:
            out.append(v)
    return out


def is_subsequence(needle: list[Any], hay: list[Any]) -> bool:
    it = iter(hay)
    return all(any(x == y for y in it) for x in needle)
