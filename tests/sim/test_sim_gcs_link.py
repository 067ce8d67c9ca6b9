"""PX4 SITL's GCS link of ``python -m sim serve``, over real UDP: what QGroundControl (listening on
14550) and MAVProxy see, commands from that link, partner-address learning, ``--no-gcs-link``,
ports already taken.

Each test listens on 127.0.0.1:14550 when that port is free (the default, QGroundControl's) and
otherwise on a free port given to ``--gcs-link-port``; the GCS link binds free ports
(``--gcs-link-local-port``), and only datagrams from those ports count, so another emulator on the
machine sending to 14550 cannot confuse a test.
"""

from __future__ import annotations

import asyncio
import io
import os
import signal
import socket
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from emulator_harness import ROOT, Emulator, open_gcs
from pymavlink.dialects.v20 import common as mav
from rich.console import Console
from udp_ports import free_udp_ports
from waiting import until_changed

from gcs.core.mission import load_mission
from gcs.mavlink import px4
from gcs.mavlink.codec import PeerCodec
from gcs.station import Options, Station

GPI = mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
DECODED = {mav.MAVLINK_MSG_ID_HEARTBEAT, mav.MAVLINK_MSG_ID_COMMAND_ACK}


def gcs_port_socket() -> socket.socket:
    """A UDP socket on 127.0.0.1:14550, or on a free port if something holds 14550."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    try:
        sock.bind(("127.0.0.1", px4.GCS_PORT))
    except OSError:
        sock.bind(("127.0.0.1", free_udp_ports(1)))
    return sock


@dataclass
class Listener(asyncio.DatagramProtocol):
    """What a ground station on the GCS port hears, per source port and in arrival order: every
    message id from the MAVLink 2 header, GLOBAL_POSITION_INT with its time_boot_ms, HEARTBEAT
    and COMMAND_ACK decoded. It keeps up with eight vehicles at 50 Hz on a loaded machine."""

    heard: dict[int, list[tuple[int, Any]]] = field(default_factory=lambda: defaultdict(list))

    def __post_init__(self) -> None:
        self.transport: asyncio.DatagramTransport | None = None
        self._codec = PeerCodec(255, 190)  # QGroundControl's ids
        self._changed = asyncio.Event()

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        if len(data) < 14 or data[0] != 0xFD:
            return
        msgid = int.from_bytes(data[7:10], "little")
        if msgid in DECODED:
            value: Any = mav.MAVLink(None).parse_buffer(data)[0]
        else:  # GLOBAL_POSITION_INT's first field is time_boot_ms; the rest is only counted
            value = int.from_bytes(data[10:14], "little") if msgid == GPI else None
        self.heard[addr[1]].append((msgid, value))
        self._changed.set()

    def send(self, msg: Any, port: int) -> None:
        assert self.transport is not None
        self.transport.sendto(self._codec.encode(msg), ("127.0.0.1", port))

    @property
    def port(self) -> int:
        assert self.transport is not None
        return int(self.transport.get_extra_info("sockname")[1])

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()

    def of(self, port: int, msgid: int) -> list[Any]:
        return [v for m, v in self.heard[port] if m == msgid]

    def clock(self, port: int) -> float:
        """The vehicle's time (s) of its last GLOBAL_POSITION_INT here, -1 before any."""
        times = self.of(port, GPI)
        return times[-1] / 1000.0 if times else -1.0

    async def until(self, cond: Callable[[], Any], timeout: float, what: str) -> Any:
        """Await ``cond()`` truthy, re-checked on every datagram; fail after ``timeout`` s."""
        return await until_changed(cond, self._changed, timeout, what)


async def listen(sock: socket.socket) -> Listener:
    loop = asyncio.get_running_loop()
    _, listener = await loop.create_datagram_endpoint(Listener, sock=sock)
    return listener


def gcs_link_args(gcs_port: int, local_base: int) -> list[str]:
    return ["--gcs-link-port", str(gcs_port), "--gcs-link-local-port", str(local_base)]


def rates_hz(listener: Listener, port: int, t0: float, t1: float) -> dict[int, float]:
    """Messages per vehicle second of each message id from ``port`` between the vehicle times
    ``t0`` and ``t1``, timed by its GLOBAL_POSITION_INTs (the GCS link's own clock, whatever the
    wall clock did): what arrived after the first of them at or after t0 and up to the first at
    or after t1."""
    log = listener.heard[port]
    gpis = [(k, v / 1000.0) for k, (m, v) in enumerate(log) if m == GPI]
    (k0, s0), (k1, s1) = (next((k, s) for k, s in gpis if s >= t) for t in (t0, t1))
    counts: dict[int, int] = defaultdict(int)
    for msgid, _ in log[k0:k1]:
        counts[msgid] += 1
    return {msgid: n / (s1 - s0) for msgid, n in counts.items()}


def emulator(who: list[str], speed: float, api_base: int, *extra: str) -> Emulator:
    """``sim serve`` for ``who`` (``--mission FILE`` or ``--vehicles N``); the API link binds
    ``api_base + 1 + i`` and sends to ``api_base`` (every vehicle)."""
    return Emulator(
        *who,
        "--speed",
        str(speed),
        "--local-port",
        str(api_base + 1),
        "--remote-port",
        str(api_base),
        "--remote-port-max",
        str(api_base),
        "--truth-port",
        "0",
        *extra,
    )


def command(sysid: int, cmd: int, *params: float) -> Any:
    p = [*params] + [0.0] * (7 - len(params))
    return mav.MAVLink_command_long_message(sysid, 1, cmd, 0, *p)


@pytest.mark.slow
@pytest.mark.flight
@pytest.mark.asyncio
@pytest.mark.timeout(300)
@pytest.mark.parametrize(("name", "rates"), [("tetrahedron", "sitl"), ("cube", None)])
async def test_the_gcs_port_sees_every_vehicle_at_px4_rates_while_the_gcs_flies(
    tmp_path: Path, name: str, rates: str | None
) -> None:
    """A mission flown by the ground station on its API links as the end-to-end tests fly it
    (their speed, command, outcome and error bars: tests/gcs/test_gcs_e2e.py), while a listener
    on the GCS port hears each vehicle, from its own GCS-link port, with HEARTBEAT at 1 Hz and
    GLOBAL_POSITION_INT at PX4's normal-mode 5 Hz (the default) or, with ``--gcs-link-rates
    sitl``, at the 50 Hz of PX4 SITL's raises."""
    path = Path(ROOT) / "missions" / f"{name}.toml"
    mission = load_mission(path).with_law("improved")
    # tests/gcs/e2e_harness.py's speeds: 2, and 3/4 of it for more than four vehicles.
    n, speed = mission.n, 2.0 if mission.n <= 4 else 1.5
    listener = await listen(gcs_port_socket())
    station_ports, vehicle_ports, link_ports = (free_udp_ports(n) for _ in range(3))
    emu = Emulator(
        *("--mission", str(path), "--speed", str(speed), "--seed", "7"),
        *("--local-port", str(vehicle_ports), "--remote-port", str(station_ports)),
        *("--remote-port-max", "65535", "--truth-port", "0"),
        *gcs_link_args(listener.port, link_ports),
        *(["--gcs-link-rates", rates] if rates else []),
    )
    await emu.start()
    try:
        assert f"GCS link ports {link_ports}..{link_ports + n - 1} to " in emu.banner
        options = Options(
            urls=[f"udpin://127.0.0.1:{station_ports + i}" for i in range(n)],
            command="acceleration",
            time_scale=speed,
            vehicle_clock=True,
            log_dir=tmp_path,
            live=False,
        )
        station = Station(mission, options, Console(file=io.StringIO(), width=200))
        budget = (60.0 + mission.duration_s + 60.0) / speed + 30.0
        report = await asyncio.wait_for(station.run(tmp_path / "report.json"), budget)
    finally:
        code, out, err = await emu.stop()
        listener.close()
    expected = px4.GCS_LINK_STREAM_SETS[rates or "normal"]
    hb = mav.MAVLINK_MSG_ID_HEARTBEAT
    t1 = min(listener.clock(link_ports + i) for i in range(n)) - 1.0
    assert t1 > 60.0, t1  # connect, climb, formation, landing: over a minute of flight
    measured = {}
    for i, sysid in enumerate(mission.sysids()):
        port = link_ports + i
        assert {m.get_srcSystem() for m in listener.of(port, hb)} == {sysid}
        measured[sysid] = rates_hz(listener, port, 5.0, t1)
        print(
            f"vehicle {sysid}: HEARTBEAT {measured[sysid][hb]:.3f} Hz, GLOBAL_POSITION_INT "
            f"{measured[sysid][GPI]:.2f} Hz over {t1 - 5.0:.0f} s"
        )
    assert report["outcome"] == "ok", (report["failure"], station.console.file.getvalue())
    assert report["landed_disarmed"] and report["released"] == []
    after = [v["pos_rmse_after_10s_m"] for v in report["vehicles"]]
    final = [v["final_mean_pos_err_m"] for v in report["vehicles"]]
    assert all(a is not None and a < 0.15 for a in after), after
    assert all(f is not None and f < 0.10 for f in final), final
    assert code == 0 and err == "", err
    assert "; GCS link rx 0 tx " in out, out  # the listener only listened
    for rates in measured.values():
        assert rates[hb] == pytest.approx(expected["HEARTBEAT"], rel=0.1)
        assert rates[GPI] == pytest.approx(expected["GLOBAL_POSITION_INT"], rel=0.1)


async def mavproxy_mode(gcs_port: int, sysid: int, mode: str, state_dir: Path) -> list[str]:
    """MAVProxy (a real process, --non-interactive) on the GCS port, targeting ``sysid``, until
    it prints ``Mode <mode>``; returns what it printed."""
    proxy = await asyncio.create_subprocess_exec(
        "mavproxy.py",
        "--non-interactive",
        "--master",
        f"udpin:127.0.0.1:{gcs_port}",
        "--target-system",
        str(sysid),
        "--state-basedir",
        str(state_dir),
        cwd=state_dir,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.STDOUT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    seen: list[str] = []

    async def read() -> None:
        assert proxy.stdout is not None
        while not any(f"Mode {mode}" in line for line in seen):
            line = (await proxy.stdout.readline()).decode(errors="replace")
            if not line:
                raise AssertionError(f"MAVProxy exited; output: {seen}")
            seen.append(line)

    try:
        await asyncio.wait_for(read(), 30)
    except TimeoutError:
        raise AssertionError(f"no 'Mode {mode}' for system {sysid} from MAVProxy: {seen}") from None
    finally:
        proxy.send_signal(signal.SIGTERM)
        await asyncio.wait_for(proxy.wait(), 15)
    return seen


@pytest.mark.asyncio
@pytest.mark.timeout(180)
async def test_commands_on_the_gcs_link_act_and_mavproxy_shows_each_vehicles_mode(
    tmp_path: Path,
) -> None:
    """QGroundControl's commands on the GCS link: ARM, DO_SET_MODE POSCTL and OFFBOARD, one
    vehicle each, are ACCEPTED with a COMMAND_ACK on that link only and change the vehicle (its
    API link's HEARTBEAT says so); then MAVProxy on the GCS port shows each vehicle's mode."""
    n, speed = 3, 2.0
    listener = await listen(gcs_port_socket())
    gcs_port = listener.port
    api = free_udp_ports(n + 1)
    station = await open_gcs(api, api + 1)  # the API link's ground station: it only listens
    link_ports = free_udp_ports(n)
    emu = emulator(["--vehicles", str(n)], speed, api, *gcs_link_args(gcs_port, link_ports))
    await emu.start()
    try:
        ports = [link_ports + i for i in range(n)]
        await listener.until(
            lambda: all(listener.clock(p) >= px4.BOOT_UNTIL_READY_S + 0.5 for p in ports),
            30,
            "every vehicle ready",
        )
        hb_id = mav.MAVLINK_MSG_ID_HEARTBEAT
        assert [listener.of(p, hb_id)[-1].get_srcSystem() for p in ports] == [1, 2, 3]
        sent = [
            (1, mav.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)),
            (2, mav.MAV_CMD_DO_SET_MODE, (1.0, px4.MainMode.POSCTL)),
            (3, mav.MAV_CMD_DO_SET_MODE, (1.0, px4.MainMode.OFFBOARD)),
        ]
        for sysid, cmd, params in sent:
            listener.send(command(sysid, cmd, *params), ports[sysid - 1])
        for sysid, cmd, _ in sent:
            acks = await listener.until(
                lambda s=sysid: listener.of(ports[s - 1], mav.MAVLINK_MSG_ID_COMMAND_ACK),
                10,
                f"the COMMAND_ACK of vehicle {sysid}",
            )
            assert [(a.command, a.result, a.get_srcSystem()) for a in acks] == [
                (cmd, px4.AckResult.ACCEPTED, sysid)
            ]
            assert (acks[0].target_system, acks[0].target_component) == (255, 190)

        # SET_MESSAGE_INTERVAL on the GCS link changes that link's streams only (PX4: one
        # stream set per MAVLink instance).
        ack_id = mav.MAVLINK_MSG_ID_COMMAND_ACK
        listener.send(command(2, mav.MAV_CMD_SET_MESSAGE_INTERVAL, GPI, -1), ports[1])
        await listener.until(lambda: len(listener.of(ports[1], ack_id)) == 2, 10, "its ACK")
        on_gcs = len(listener.of(ports[1], GPI))

        def api_gpi() -> int:
            return sum(1 for r in station.of_type("GLOBAL_POSITION_INT") if r.msg.sysid == 2)

        on_api, t = api_gpi(), listener.clock(ports[2])
        await listener.until(lambda: listener.clock(ports[2]) > t + 1.0, 10, "a second more")
        assert len(listener.of(ports[1], GPI)) <= on_gcs + 2  # at most what was in flight
        assert api_gpi() >= on_api + 40  # 50 Hz on the API link still

        def api_heartbeat(sysid: int) -> Any:
            beats = [r.msg for r in station.of_type("HEARTBEAT") if r.msg.get_srcSystem() == sysid]
            return beats[-1] if beats else None

        wanted = {
            1: lambda hb: hb.base_mode & px4.BaseMode.SAFETY_ARMED,
            2: lambda hb: hb.custom_mode == px4.Px4Mode.POSCTL,
            3: lambda hb: hb.custom_mode == px4.Px4Mode.OFFBOARD,
        }
        for sysid, ok in wanted.items():
            await station.until(
                lambda s=sysid, ok=ok: (hb := api_heartbeat(s)) is not None and ok(hb),
                10,
                f"vehicle {sysid}'s new state on its API link",
            )
        assert station.of_type("COMMAND_ACK") == []  # replies go back where the command came from
        listener.close()  # the GCS port is MAVProxy's now
        for sysid, mode in ((1, "LOITER"), (2, "POSCTL"), (3, "OFFBOARD")):
            await mavproxy_mode(gcs_port, sysid, mode, tmp_path)
    finally:
        code, _out, err = await emu.stop()
        listener.close()
    assert code == 0 and err == "", err


@pytest.mark.asyncio
@pytest.mark.timeout(60)
async def test_the_gcs_link_answers_whoever_spoke_last_like_px4() -> None:
    """A peer on another port talking to vehicle 1's GCS link gets its reply and, from then on,
    that vehicle's GCS-link streams; vehicle 2 still sends to the GCS port."""
    listener = await listen(gcs_port_socket())
    api = free_udp_ports(3)
    link_ports = free_udp_ports(2)
    emu = emulator(["--vehicles", "2"], 2.0, api, *gcs_link_args(listener.port, link_ports))
    await emu.start()
    try:
        await listener.until(lambda: listener.clock(link_ports) > 1.0, 20, "vehicle 1's streams")
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        peer.bind(("127.0.0.1", 0))
        other = await listen(peer)
        request = command(1, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        other.send(request, link_ports)
        await other.until(
            lambda: other.of(link_ports, mav.MAVLINK_MSG_ID_COMMAND_ACK), 10, "the ACK"
        )
        assert len(other.of(link_ports, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)) == 1
        heard = len(listener.of(link_ports, GPI))
        await other.until(lambda: len(other.of(link_ports, GPI)) >= 50, 10, "the streams follow")
        t = listener.clock(link_ports + 1)
        await listener.until(lambda: listener.clock(link_ports + 1) > t + 1.0, 10, "vehicle 2")
        assert len(listener.of(link_ports, GPI)) <= heard + 5  # at most what was in flight
    finally:
        code, _out, err = await emu.stop()
        listener.close()
    assert code == 0 and err == "", err


@pytest.mark.asyncio
@pytest.mark.timeout(60)
async def test_no_gcs_link_sends_nothing_to_the_gcs_port() -> None:
    """``--no-gcs-link``: the API link streams, the GCS port hears nothing and no GCS-link port
    is bound. The GCS port is a private one here: other emulators on the machine may send to
    14550 (the default) while this test runs."""
    gcs_port = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs_port.bind(("127.0.0.1", 0))
    listener = await listen(gcs_port)
    api = free_udp_ports(3)
    link_ports = free_udp_ports(2)
    station = await open_gcs(api, api + 1)
    args = gcs_link_args(listener.port, link_ports)
    emu = emulator(["--vehicles", "2"], 4.0, api, *args, "--no-gcs-link")
    await emu.start()
    try:
        assert "GCS link" not in emu.banner, emu.banner
        await station.until_time(5.0, 4.0)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind(("127.0.0.1", link_ports))  # free: the emulator bound nothing there
    finally:
        code, out, err = await emu.stop()
        listener.close()
    assert listener.heard == {}
    assert code == 0 and err == "" and "GCS link" not in out, (out, err)


@pytest.mark.asyncio
@pytest.mark.timeout(60)
async def test_a_gcs_link_port_taken_turns_the_gcs_link_off_in_one_line() -> None:
    """Another process on a GCS-link port (a second emulator, PX4 SITL): one line on stderr, the
    API link serves on; with nobody on the GCS port the sends are counted, never an error."""
    api = free_udp_ports(3)
    link_ports = free_udp_ports(2)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", link_ports + 1))
        station = await open_gcs(api, api + 1)
        emu = emulator(["--vehicles", "2"], 4.0, api, *gcs_link_args(free_udp_ports(1), link_ports))
        await emu.start()
        try:
            assert "GCS link" not in emu.banner, emu.banner
            await station.until_time(3.0, 4.0)
        finally:
            code, _out, err = await emu.stop()
    assert code == 0, err
    assert err.strip().count("\n") == 0 and err.startswith("sim serve: GCS link off: "), err
    assert "Address already in use" in err or "in use" in err, err
