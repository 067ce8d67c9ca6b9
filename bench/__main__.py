"""Every benchmark the README quotes, one after the other: ``python -m bench``.

Each part prints its own figures; run them in one go so they are measured on the same machine
state (these 2-core machines are noisy: compare figures from the same run).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
PARTS = ("core.py", "emulator.py", "gcs.py")


def main() -> int:
    status = 0
    for part in PARTS:
        print(f"== bench/{part}", flush=True)
        status |= subprocess.run(
            [sys.executable, str(HERE / part)], cwd=HERE.parent, check=False
        ).returncode
    return status


if __name__ == "__main__":
    sys.exit(main())
