"""Every benchmark the README quotes, one after the other: ``python -m bench``; one of them:
``python -m bench sweep`` (core, emulator, gcs, sweep).

Each part prints its own figures; run them in one go so they are measured on the same machine
state (these 2-core machines are noisy: compare figures from the same run).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
PARTS = ("core.py", "emulator.py", "gcs.py", "sweep.py")


def main(argv: list[str]) -> int:
    chosen = [f"{name}.py" for name in argv] or list(PARTS)
    unknown = [c for c in chosen if c not in PARTS]
    if unknown:
        print(f"unknown benchmark {unknown[0][:-3]!r}: expected one of core, emulator, gcs, sweep")
        return 2
    status = 0
    for part in chosen:
        print(f"== bench/{part}", flush=True)
        status |= subprocess.run(
            [sys.executable, str(HERE / part)], cwd=HERE.parent, check=False
        ).returncode
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
