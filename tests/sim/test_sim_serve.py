"""``python -m sim serve`` over real UDP: stream rates, ports, the shared endpoint, faults,
malformed input, user mistakes, signals, and MAVProxy as a client."""

from __future__ import annotations

import asyncio
import itertools
import json
import os
import signal
import socket
import sys

import pytest
from emulator_harness import ROOT, Emulator, open_gcs
from pymavlink.dialects.v20 import common as mav
from udp_ports import free_udp_ports

from gcs.mavlink import px4

SPEED = 5.0


def _emu(base: int, *extra: str, vehicles: int = 1, speed: float = SPEED) -> Emulator:
    return Emulator.at(base, speed, *extra, vehicles=vehicles)


def _count(gcs, kind: str, t0: float, t1: float, sysid: int = 1) -> int:
    return sum(1 for r in gcs.of_type(kind) if t0 <= r.t < t1 and r.msg.get_srcSystem() == sysid)


@pytest.mark.asyncio
@pytest.mark.timeout(60)
async def test_default_streams_and_message_intervals_at_px4_rates() -> None:
    base = free_udp_ports(2)
    gcs = await open_gcs(base, base + 1)
    emu = _emu(base)
    await emu.start()
    try:
        await gcs.until_time(25.0, SPEED)
        # Every default stream pymavlink's common dialect can encode (not CURRENT_MODE).
        encodable = {
            n: hz
            for n, hz in px4.DEFAULT_STREAM_RATES_HZ.items()
            if hasattr(mav, f"MAVLINK_MSG_ID_{n}")
        }
        assert set(px4.DEFAULT_STREAM_RATES_HZ) - set(encodable) == {"CURRENT_MODE"}
        for name, hz in encodable.items():
            rate = _count(gcs, name, 5.0, 25.0) / 20.0
            assert rate == pytest.approx(hz, rel=0.1), name

        # GET / SET_MESSAGE_INTERVAL on LOCAL_POSITION_NED, as in the commands capture.
        def cmd(command: int, *p: float) -> None:
            params = [*p] + [0.0] * (7 - len(p))
            gcs.send(mav.MAVLink_command_long_message(1, 1, command, 0, *params))

        lpn = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED
        cmd(mav.MAV_CMD_GET_MESSAGE_INTERVAL, lpn)
        reply = await gcs.until(lambda: gcs.of_type("MESSAGE_INTERVAL"), 5, "MESSAGE_INTERVAL")
        assert reply[0].msg.interval_us == 33333
        rates = []
        for interval in (20000, -1, 0):
            cmd(mav.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, interval)
            t = gcs.clock
            await gcs.until_time(t + 6.0, SPEED)
            rates.append(_count(gcs, "LOCAL_POSITION_NED", t + 1.0, t + 6.0) / 5.0)
        assert rates[0] == pytest.approx(49.8, rel=0.1)
        assert rates[1] == 0
        assert rates[2] == pytest.approx(29.5, rel=0.1)
    finally:
        code, _out, err = await emu.stop()
    assert code == 0, err


@pytest.mark.asyncio
@pytest.mark.timeout(60)
async def test_remote_port_is_capped_like_px4() -> None:
    base = free_udp_ports(6)
    low, high = await open_gcs(base, base + 3), await open_gcs(base + 1, base + 4)
    emu = Emulator(
        "--vehicles",
        "3",
        "--speed",
        str(SPEED),
        "--local-port",
        str(base + 3),
        "--remote-port",
        str(base),
        "--remote-port-max",
        str(base + 1),
    )
    await emu.start()
    try:
        await high.until(
            lambda: {r.msg.get_srcSystem() for r in high.of_type("HEARTBEAT")} == {2, 3},
            10,
            "sysids 2 and 3 on the capped port",
        )
        assert {r.msg.get_srcSystem() for r in low.of_type("HEARTBEAT")} == {1}
    finally:
        code, _out, err = await emu.stop()
    assert code == 0, err


@pytest.mark.asyncio
@pytest.mark.timeout(60)
async def test_shared_endpoint_tells_vehicles_apart_by_sysid() -> None:
    base = free_udp_ports(2)
    gcs = await open_gcs(base, base + 1)
    emu = Emulator.shared(base + 1, base, SPEED, vehicles=3)
    await emu.start()
    try:
        await gcs.until(
            lambda: {r.msg.get_srcSystem() for r in gcs.of_type("LOCAL_POSITION_NED")} == {1, 2, 3},
            10,
            "three vehicles on one port",
        )
        gcs.send(
            mav.MAVLink_command_long_message(
                2,
                1,
                mav.MAV_CMD_REQUEST_MESSAGE,
                0,
                mav.MAVLINK_MSG_ID_HOME_POSITION,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )
        acks = await gcs.until(lambda: gcs.of_type("COMMAND_ACK"), 5, "ACK")
        await gcs.until_time(gcs.clock + 1.0, SPEED)
        assert [a.msg.get_srcSystem() for a in gcs.of_type("COMMAND_ACK")] == [2]
        assert acks[0].msg.result == 0
        homes = {r.msg.get_srcSystem(): r.msg for r in gcs.of_type("HOME_POSITION")}
        assert homes[2].longitude > homes[1].longitude  # vehicle 2 stands 5 m east
        for r in gcs.of_type("LOCAL_POSITION_NED"):
            # Each its own origin: 0 up to the estimate's error, not vehicle 2's 5 m east.
            assert abs(r.msg.x) < 1.0 and abs(r.msg.y) < 1.0
    finally:
        code, _out, err = await emu.stop()
    assert code == 0, err


@pytest.mark.asyncio
@pytest.mark.timeout(60)
async def test_faults_at_run_time_and_scripted(tmp_path) -> None:
    base = free_udp_ports(5)
    g1, g2 = await open_gcs(base, base + 2), await open_gcs(base + 1, base + 3)
    script = tmp_path / "faults.json"
    script.write_text(
        json.dumps([{"t": 3.0, "sysid": 2, "kill": True}, {"t": 5.0, "sysid": 2, "revive": True}])
    )
    emu = Emulator(
        "--vehicles",
        "2",
        "--speed",
        str(SPEED),
        "--local-port",
        str(base + 2),
        "--remote-port",
        str(base),
        "--remote-port-max",
        str(base + 1),
        "--seed",
        "7",
        "--fault-script",
        str(script),
        "--control-port",
        str(base + 4),
    )
    await emu.start()
    try:
        await g1.until_time(7.0, SPEED)
        t2 = sorted(r.msg.time_boot_ms / 1000 for r in g2.of_type("ATTITUDE"))
        gaps = [b - a for a, b in itertools.pairwise(t2)]
        assert max(gaps) == pytest.approx(2.0, abs=0.1)  # killed from 3 s to 5 s
        # At run time: half the datagrams of vehicle 2 lost, then 0.5 s more latency.
        ctl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        ctl.settimeout(5)
        ctl.sendto(json.dumps({"sysid": 2, "loss_down": 0.5}).encode(), ("127.0.0.1", base + 4))
        assert json.loads(ctl.recv(1000))["ok"]
        t = g1.clock
        await g1.until_time(t + 4.0, SPEED)
        lost = [r for r in g2.of_type("ATTITUDE") if t + 0.5 <= r.msg.time_boot_ms / 1000 < t + 3.5]
        assert 100 < len(lost) < 200  # 300 sent at 100 Hz
        ctl.sendto(
            json.dumps({"sysid": 2, "loss_down": 0, "latency_down": 0.5}).encode(),
            ("127.0.0.1", base + 4),
        )
        assert json.loads(ctl.recv(1000))["ok"]
        ctl.sendto(b'{"sysid": 9, "kill": true}', ("127.0.0.1", base + 4))
        assert "unknown sysid" in json.loads(ctl.recv(1000))["error"]
        ctl.close()
        await g1.until_time(g1.clock + 2.0, SPEED)
        lag = g1.clock - g2.of_type("ATTITUDE")[-1].msg.time_boot_ms / 1000
        assert lag == pytest.approx(0.5, abs=0.1)
    finally:
        code, _out, err = await emu.stop()
    assert code == 0, err


@pytest.mark.asyncio
@pytest.mark.timeout(60)
async def test_malformed_and_misaddressed_datagrams_are_dropped() -> None:
    base = free_udp_ports(2)
    gcs = await open_gcs(base, base + 1)
    emu = _emu(base)
    await emu.start()
    try:
        await gcs.until_time(1.0, SPEED)
        gcs.send_raw(b"\x00garbage, not MAVLink\xff" * 3)
        gcs.send_raw(b"\xfd\x09")  # a truncated MAVLink 2 header
        gcs.send(
            mav.MAVLink_command_long_message(
                42, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0
            )
        )
        gcs.send(
            mav.MAVLink_command_long_message(
                1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0
            )
        )
        await gcs.until(lambda: gcs.of_type("COMMAND_ACK"), 5, "ACK to the right sysid")
        await gcs.until_time(gcs.clock + 1.0, SPEED)
        assert len(gcs.of_type("COMMAND_ACK")) == 1  # the one for sysid 42 got no reply
        assert len(gcs.of_type("AUTOPILOT_VERSION")) == 1
    finally:
        code, out, err = await emu.stop()
    assert code == 0, err
    assert "malformed 1" in out or "malformed 2" in out, out


def _run_cli(*args: str) -> tuple[int, str]:
    import subprocess

    proc = subprocess.run(
        [sys.executable, "-m", "sim", "serve", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    return proc.returncode, proc.stderr


@pytest.mark.timeout(120)
def test_user_mistakes_give_one_line_not_a_traceback() -> None:
    base = free_udp_ports(2)
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("127.0.0.1", base + 1))
    try:
        code, err = _run_cli(
            "--vehicles",
            "1",
            "--local-port",
            str(base + 1),
            "--remote-port",
            str(base),
            "--duration",
            "1",
        )
    finally:
        blocker.close()
    assert code == 2 and "Traceback" not in err
    assert err.strip().count("\n") == 0 and f"cannot bind 127.0.0.1:{base + 1}" in err
    for args in (
        ["--vehicles", "1", "--speed", "-1"],
        ["--mission", "/nonexistent.toml"],
        ["--vehicles", "0"],
        ["--vehicles", "300"],
    ):
        code, err = _run_cli(*args, "--local-port", str(base + 1), "--duration", "1")
        assert code == 2 and "Traceback" not in err, (args, err)
    for args in (
        ["--local-port", "70000"],
        ["--local-port", "65534", "--vehicles", "3"],
        ["--noise", "-1"],
        ["--shared-port", "65536"],
    ):
        code, err = _run_cli("--vehicles", "1", "--duration", "1", *args)
        # argparse's usage lines, then the one error line; ours: just the error line.
        assert code == 2 and "Traceback" not in err, (args, err)
        assert "error: " in err.strip().splitlines()[-1], (args, err)


@pytest.mark.timeout(120)
def test_mistakes_in_the_files_given_are_one_line(tmp_path) -> None:
    """A fault script or key file the user got wrong, in any way: one line, exit code 2."""
    base = free_udp_ports(2)
    files = {
        "not JSON": "{t: 1",
        "not a list": '{"t": 1}',
        "a time that is a list": '[{"t": [1], "sysid": 1, "kill": true}]',
        "a sysid that is a list": '[{"t": 1, "sysid": [1], "kill": true}]',
        "a loss that is text": '[{"t": 1, "sysid": 1, "loss_up": "half"}]',
        "a loss that is NaN": '[{"t": 1, "sysid": 1, "loss_up": NaN}]',
    }
    cases = [["--fault-script", str(tmp_path / "missing.json")]]
    for name, text in files.items():
        path = tmp_path / f"{name}.json"
        path.write_text(text, encoding="utf-8")
        cases.append(["--fault-script", str(path)])
    (tmp_path / "empty.key").write_bytes(b"")
    cases += [["--signing-key", str(tmp_path / "empty.key")]]
    cases += [["--signing-key", str(tmp_path / "missing.key")]]
    for args in cases:
        code, err = _run_cli(
            "--vehicles", "1", "--local-port", str(base + 1), "--duration", "1", *args
        )
        assert code == 2 and "Traceback" not in err, (args, err)
        assert err.strip().count("\n") == 0 and err.startswith("sim serve: error: "), (args, err)


BUGGY = """
import sys
{patch}
from sim.__main__ import main
sys.exit(main(sys.argv[1:]))
"""


def _run_buggy(patch: str, *args: str, send_to: int | None = None) -> tuple[int, str, str]:
    """``sim serve`` with ``patch`` applied first (a bug planted); optionally one HEARTBEAT sent
    to the vehicle's port once it listens."""
    import subprocess

    proc = subprocess.Popen(
        [sys.executable, "-c", BUGGY.format(patch=patch), "serve", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    if send_to is not None:
        assert proc.stdout is not None
        assert proc.stdout.readline().startswith("sim serve: ")  # listening
        packet = mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav.MAVLink(None, 255, 190))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(bytes(packet), ("127.0.0.1", send_to))
    out, err = proc.communicate(timeout=60)
    return proc.returncode, out, err


@pytest.mark.timeout(120)
def test_a_bug_before_serving_shows_its_traceback() -> None:
    """A ValueError of ours is no user mistake: not one tidy line but the traceback."""
    base = free_udp_ports(2)
    patch = (
        "import sim.emulator.serve as serve\n"
        "def broken(*args, **kwargs):\n"
        "    raise ValueError('a bug of ours')\n"
        "serve.fleet_options = broken\n"
    )
    code, _out, err = _run_buggy(patch, "--vehicles", "1", "--local-port", str(base + 1))
    assert code == 1, err
    assert "Traceback" in err and "ValueError: a bug of ours" in err, err


@pytest.mark.timeout(120)
def test_a_bug_in_a_packet_handler_stops_the_emulator_with_its_traceback() -> None:
    """A handler that raises is not a malformed packet to count and forget: the emulator stops
    (its closing line still printed) and the traceback shows where."""
    base = free_udp_ports(2)
    patch = (
        "from sim.emulator.mavface import MavFace\n"
        "def broken(self, t, msg, link=0):\n"
        "    raise TypeError('a bug in a handler')\n"
        "MavFace.handle = broken\n"
    )
    args = ("--vehicles", "1", "--local-port", str(base + 1), "--remote-port", str(base))
    code, out, err = _run_buggy(patch, *args, "--duration", "30", send_to=base + 1)
    assert code == 1, (out, err)
    assert "Traceback" in err and "TypeError: a bug in a handler" in err, err
    assert "in broken" in err  # the traceback reaches the handler itself
    assert "malformed 0" in out and "sim serve: stopped at" in out, out


@pytest.mark.asyncio
@pytest.mark.timeout(60)
async def test_sigint_stops_cleanly() -> None:
    base = free_udp_ports(2)
    gcs = await open_gcs(base, base + 1)
    emu = _emu(base, speed=1.0)
    await emu.start()
    await gcs.until(lambda: gcs.of_type("HEARTBEAT"), 10, "a heartbeat")
    emu.proc.send_signal(signal.SIGINT)
    await asyncio.wait_for(emu.proc.wait(), 10)
    code, out, err = await emu.stop()
    assert code == 0 and "Traceback" not in err
    assert "stopped at" in out


def _running(pid: int) -> bool:
    """The process exists and is not a zombie waiting for a reaper."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rpartition(")")[2].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.asyncio
@pytest.mark.timeout(90)
async def test_exit_with_parent_stops_when_its_launcher_dies(tmp_path) -> None:
    """A launcher (a stand-in for a ground station or a test run) starts the emulator and is
    killed: the emulator stops by itself instead of running on."""
    base = free_udp_ports(2)
    log = tmp_path / "sim.log"
    serve = [sys.executable, "-m", "sim", "serve", "--exit-with-parent", "--vehicles", "1"]
    serve += ["--local-port", str(base), "--remote-port", str(base + 1)]
    serve += ["--remote-port-max", str(base + 1)]
    launcher = (
        "import subprocess, sys\n"
        f"p = subprocess.Popen({serve!r}, stdout=open({str(log)!r}, 'w'))\n"
        "print(p.pid, flush=True)\n"
        "sys.stdin.read()\n"
    )
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-c",
        launcher,
        stdin=asyncio.subprocess.PIPE,
        stdout=asyncio.subprocess.PIPE,
        cwd=ROOT,
    )
    assert proc.stdout is not None
    pid = int(await asyncio.wait_for(proc.stdout.readline(), 30))
    try:
        async with asyncio.timeout(60):
            while "sim serve:" not in log.read_text():
                await asyncio.sleep(0.05)
        proc.kill()
        await proc.wait()
        async with asyncio.timeout(10):
            while _running(pid):
                await asyncio.sleep(0.05)
    finally:
        if _running(pid):
            os.kill(pid, signal.SIGKILL)
    text = log.read_text()
    assert "the parent process is gone; stopping" in text and "stopped at" in text, text


@pytest.mark.asyncio
@pytest.mark.timeout(90)
async def test_mavproxy_shows_mode_and_arming(tmp_path) -> None:
    """MAVProxy (--non-interactive) on the vehicle's link, commands through its --out port."""
    base = free_udp_ports(3)
    emu = _emu(base, speed=1.0)
    await emu.start()
    relay = await open_gcs(base + 2, base)  # receives MAVProxy's --out copy
    proxy = await asyncio.create_subprocess_exec(
        "mavproxy.py",
        "--non-interactive",
        "--master",
        f"udpin:127.0.0.1:{base}",
        "--out",
        f"udpout:127.0.0.1:{base + 2}",
        "--state-basedir",
        str(tmp_path),
        cwd=tmp_path,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.STDOUT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    seen: list[str] = []

    async def read_until(text: str, timeout: float) -> None:
        async def loop() -> None:
            assert proxy.stdout is not None
            while not any(text in line for line in seen):
                line = (await proxy.stdout.readline()).decode(errors="replace")
                if not line:
                    raise AssertionError(f"MAVProxy exited; output: {seen}")
                seen.append(line)

        try:
            await asyncio.wait_for(loop(), timeout)
        except TimeoutError:
            raise AssertionError(f"no {text!r} from MAVProxy: {seen}") from None

    try:
        await read_until("Mode LOITER", 20)
        await relay.until(lambda: relay.of_type("HEARTBEAT"), 10, "MAVProxy's --out traffic")
        await relay.until(
            lambda: (
                relay.of_type("SYS_STATUS")
                and relay.of_type("SYS_STATUS")[-1].msg.onboard_control_sensors_health
                & px4.SYS_STATUS_PREARM_CHECK
            ),
            15,
            "armable",
        )
        # Arm through MAVProxy: it forwards what its --out peer sends to the vehicle.
        relay.send(
            mav.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), to=relay.last_addr
        )
        await read_until("ARMED", 20)
    finally:
        proxy.send_signal(signal.SIGTERM)
        await asyncio.wait_for(proxy.wait(), 15)
        code, _out, err = await emu.stop()
    assert code == 0, err


@pytest.mark.asyncio
@pytest.mark.timeout(60)
async def test_params_mission_ping_timesync_and_command_int() -> None:
    base = free_udp_ports(2)
    gcs = await open_gcs(base, base + 1)
    emu = _emu(base, vehicles=1)
    await emu.start()
    try:
        await gcs.until_time(5.0, SPEED)  # booted: ready to arm
        gcs.send(mav.MAVLink_param_request_list_message(1, 1))
        n = len(px4.PARAM_DEFAULTS)
        await gcs.until(lambda: len(gcs.of_type("PARAM_VALUE")) >= n, 5, "every parameter")
        values = gcs.of_type("PARAM_VALUE")
        by_name = {v.msg.param_id: v.msg for v in values}
        assert set(by_name) == set(px4.PARAM_DEFAULTS)
        assert {v.msg.param_count for v in values} == {len(px4.PARAM_DEFAULTS)}
        sysid = by_name["MAV_SYS_ID"]
        assert px4.param_from_wire(sysid.param_value, sysid.param_type) == 1  # bytewise int32
        gcs.send(
            mav.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 2.5, px4.MAV_PARAM_TYPE_REAL32)
        )
        await gcs.until(lambda: len(gcs.of_type("PARAM_VALUE")) > len(values), 5, "PARAM_SET echo")
        assert gcs.of_type("PARAM_VALUE")[-1].msg.param_value == 2.5
        gcs.send(mav.MAVLink_mission_request_list_message(1, 1, mav.MAV_MISSION_TYPE_MISSION))
        count = await gcs.until(lambda: gcs.of_type("MISSION_COUNT"), 5, "MISSION_COUNT")
        assert count[0].msg.count == 0
        gcs.send(mav.MAVLink_ping_message(123456, 7, 0, 0))
        await gcs.until(
            lambda: [p for p in gcs.of_type("PING") if p.msg.target_system == 255], 5, "PING answer"
        )
        answer = next(p.msg for p in gcs.of_type("PING") if p.msg.target_system == 255)
        assert (answer.time_usec, answer.seq, answer.target_component) == (123456, 7, 190)
        own = [p.msg for p in gcs.of_type("PING") if p.msg.target_system == 0]
        assert own, "PX4 pings at 1 Hz itself"
        gcs.send(mav.MAVLink_timesync_message(0, 987654321))
        reply = await gcs.until(
            lambda: [t.msg for t in gcs.of_type("TIMESYNC") if t.msg.ts1 == 987654321],
            5,
            "TIMESYNC answer",
        )
        assert reply[0].tc1 > 0  # the vehicle's clock in ns, as PX4 answers
        # COMMAND_INT goes through the same command handler as COMMAND_LONG.
        gcs.send(
            mav.MAVLink_command_int_message(
                1, 1, 0, mav.MAV_CMD_DO_SET_MODE, 0, 0, 1, 6, 0, 0, 0, 0, 0
            )
        )
        ack = await gcs.until(lambda: gcs.of_type("COMMAND_ACK"), 5, "COMMAND_INT ACK")
        assert (ack[0].msg.command, ack[0].msg.result) == (mav.MAV_CMD_DO_SET_MODE, 0)
        await gcs.until(
            lambda: (
                gcs.of_type("HEARTBEAT")
                and gcs.of_type("HEARTBEAT")[-1].msg.custom_mode == px4.Px4Mode.OFFBOARD
            ),
            5,
            "OFFBOARD",
        )
    finally:
        code, _out, err = await emu.stop()
    assert code == 0, err
