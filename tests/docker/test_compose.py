"""docker compose up flies a formation: a real Docker engine, a real image, real containers.

The machine has no running engine and no registry, so the test brings its own (issue 5): Debian's
docker.io (20.10) and docker-compose (1.29) are installed when missing, a private dockerd runs with
its own socket and data root under a temporary directory and with no container network at all
(--bridge=none --iptables=false --ip-forward=false --ip-masq=false: host networking only), the base
image is a debootstrapped bookworm with python3 imported into it, and the project image is built
on it from a wheelhouse prepared on the host (no network inside the build). Then
``docker-compose up --abort-on-container-exit`` flies the tetrahedron and the test reads the GCS's
report and tlog. dockerd and the containers are always stopped, dockerd by its pid.

Runs when CI=true or FORMATION_DOCKER_TEST=1 (it installs packages and takes a few minutes);
otherwise, and when dockerd cannot start, it is skipped with the reason.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from processes import stop_group

REPO = Path(__file__).resolve().parents[2]
DOCKER = "/usr/bin/docker"  # Debian's client, matching its 20.10 engine
PACKAGES = {
    "dockerd": "docker.io",
    "docker-compose": "docker-compose",
    "debootstrap": "debootstrap",
}
BASE_IMAGE = "formation-base:bookworm"
PROJECT = "formationtest"

pytestmark = [
    pytest.mark.docker,
    pytest.mark.skipif(
        os.environ.get("CI") != "true" and os.environ.get("FORMATION_DOCKER_TEST") != "1",
        reason="the compose test installs Docker and takes minutes: set FORMATION_DOCKER_TEST=1 "
        "(CI=true runs it)",
    ),
]


def _run(
    cmd: list[str], timeout: float, env: dict[str, str] | None = None, **kw: object
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        cmd, timeout=timeout, env=env, text=True, capture_output=True, check=False, **kw
    )  # type: ignore[call-overload]


def _ensure_packages() -> None:
    missing = [pkg for tool, pkg in PACKAGES.items() if shutil.which(tool) is None]
    if not Path(DOCKER).exists():
        missing.append("docker.io")
    if not missing:
        return
    _run(["apt-get", "update", "-qq"], 600)
    out = _run(
        ["apt-get", "install", "-y", "-qq", *sorted(set(missing))],
        900,
        env=dict(os.environ, DEBIAN_FRONTEND="noninteractive"),
    )
    if out.returncode != 0:
        pytest.skip(f"cannot install {missing}: {out.stderr[-500:]}")


def _wait(predicate: Callable[[], bool], timeout: float) -> bool:
    """Poll an external daemon until ``predicate`` holds or ``timeout`` passes."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.5)  # the condition is re-checked; nothing is assumed to have happened
    return predicate()


def test_compose_file_validates(tmp_path: Path) -> None:
    """docker-compose config accepts the file, with host networking and no other network."""
    _ensure_packages()
    env = dict(os.environ, MISSION="missions/octahedron.toml", LOGS=str(tmp_path))
    out = _run(["docker-compose", "config"], 60, env, cwd=REPO)
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("network_mode: host") == 2
    assert "networks:" not in out.stdout
    assert "missions/octahedron.toml" in out.stdout


@pytest.fixture(scope="module")
def docker_env(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, str]]:
    """A private dockerd; yields the environment that points docker and docker-compose at it."""
    _ensure_packages()
    root = tmp_path_factory.mktemp("dockerd")
    sock = root / "docker.sock"
    log = (root / "dockerd.log").open("w")
    proc = subprocess.Popen(
        [
            "dockerd",
            f"--host=unix://{sock}",
            f"--data-root={root / 'data'}",
            f"--exec-root={root / 'exec'}",
            f"--pidfile={root / 'docker.pid'}",
            "--bridge=none",
            "--iptables=false",
            "--ip-forward=false",
            "--ip-masq=false",
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    env = dict(os.environ, DOCKER_HOST=f"unix://{sock}", COMPOSE_PROJECT_NAME=PROJECT)
    try:
        _wait(
            lambda: proc.poll() is not None or _run([DOCKER, "info"], 10, env).returncode == 0, 60
        )
        if proc.poll() is not None or _run([DOCKER, "info"], 10, env).returncode != 0:
            reason = (root / "dockerd.log").read_text()[-800:]
            print(f"SKIP: dockerd could not start on this machine:\n{reason}", file=sys.stderr)
            pytest.skip(f"dockerd could not start: {reason.strip().splitlines()[-1:]}")
        yield env
    finally:
        _run(["docker-compose", "down", "--remove-orphans", "-t", "5"], 120, env, cwd=REPO)
        stop_group(proc, signal.SIGTERM, 60)
        log.close()
        _unmount_below(root)
        shutil.rmtree(root, ignore_errors=True)


def _unmount_below(root: Path) -> None:
    """dockerd leaves its network-namespace mount (exec/netns/default) behind; lift it."""
    mounts = [line.split()[1] for line in Path("/proc/mounts").read_text().splitlines()]
    for target in sorted((m for m in mounts if m.startswith(str(root))), reverse=True):
        _run(["umount", "-l", target], 30)


@pytest.fixture(scope="module")
def base_image(docker_env: dict[str, str], tmp_path_factory: pytest.TempPathFactory) -> str:
    """A minimal bookworm with python3, imported as an image (no registry here)."""
    root = tmp_path_factory.mktemp("bookworm") / "root"
    out = _run(
        [
            "debootstrap",
            "--variant=minbase",
            "--include=python3,python3-venv,python3-pip,ca-certificates",
            "bookworm",
            str(root),
        ],
        900,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    # pip inside the image trusts what the host's pip trusts (its configured CA bundle)
    cert = _run([sys.executable, "-m", "pip", "config", "get", "global.cert"], 60).stdout.strip()
    if cert and Path(cert).is_file():
        shutil.copy(cert, root / "etc/ssl/certs/ca-certificates.crt")
    tar = subprocess.Popen(["tar", "-C", str(root), "-c", "."], stdout=subprocess.PIPE)
    imp = _run([DOCKER, "import", "-", BASE_IMAGE], 600, docker_env, stdin=tar.stdout)
    tar.wait(600)
    assert imp.returncode == 0, imp.stderr
    shutil.rmtree(root, ignore_errors=True)
    return BASE_IMAGE


@pytest.fixture(scope="module")
def project_image(docker_env: dict[str, str], base_image: str) -> dict[str, str]:
    """The project's image built by docker-compose from a host wheelhouse."""
    wheels = REPO / ".wheelhouse"
    for cmd in (
        [sys.executable, "-m", "pip", "wheel", "-q", str(REPO), "-w", str(wheels)],
        [
            sys.executable,
            "-m",
            "pip",
            "download",
            "-q",
            "setuptools>=68",
            "wheel",
            "-d",
            str(wheels),
        ],
    ):
        out = _run(cmd, 900)
        assert out.returncode == 0, out.stderr[-2000:]
    env = dict(docker_env, BASE=base_image, PIP_ARGS="--no-index --find-links /src/.wheelhouse")
    out = _run(["docker-compose", "build"], 1200, env, cwd=REPO)
    assert out.returncode == 0, (out.stdout + out.stderr)[-3000:]
    return env


@pytest.mark.flight
@pytest.mark.timeout(3000)
def test_compose_up_flies_the_tetrahedron(project_image: dict[str, str], tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    logs.mkdir()
    env = dict(project_image, MISSION="missions/tetrahedron.toml", SPEED="2", LOGS=str(logs))
    up = _run(["docker-compose", "up", "--abort-on-container-exit"], 900, env, cwd=REPO)
    output = up.stdout + up.stderr
    assert up.returncode == 0, output[-4000:]
    report = json.loads((logs / "report.json").read_text())
    assert report["mission"] == "tetrahedron"
    assert len(report["vehicles"]) == 4
    assert report["outcome"] == "ok" and report["landed_disarmed"], report
    for vehicle in report["vehicles"]:
        assert vehicle["final_mean_pos_err_m"] < 0.10, vehicle
    _assert_landed_and_disarmed(logs / "flight.tlog", {1, 2, 3, 4})


def _assert_landed_and_disarmed(tlog: Path, sysids: set[int]) -> None:
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(tlog))
    armed: dict[int, bool] = {}
    landed: dict[int, int] = {}
    while (msg := conn.recv_match(type=["HEARTBEAT", "EXTENDED_SYS_STATE"])) is not None:
        src = msg.get_srcSystem()
        if src not in sysids:
            continue
        if msg.get_type() == "HEARTBEAT":
            armed[src] = bool(msg.base_mode & 0x80)
        else:
            landed[src] = msg.landed_state
    assert set(armed) == sysids and not any(armed.values()), armed
    assert all(landed.get(s) == 1 for s in sysids), landed  # MAV_LANDED_STATE_ON_GROUND
