"""Stopping the real processes tests start: politely first, then for sure."""

from __future__ import annotations

import os
import signal
import subprocess


def stop_group(
    proc: subprocess.Popen[bytes] | subprocess.Popen[str], sig: int, grace_s: float
) -> None:
    """Send ``sig`` to ``proc``'s process group (started with start_new_session=True), wait up to
    ``grace_s``, then SIGKILL the group; a process that already exited is left alone."""
    if proc.poll() is not None:
        return
    os.killpg(proc.pid, sig)
    try:
        proc.wait(grace_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
