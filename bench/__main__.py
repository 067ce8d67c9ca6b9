"""Every benchmark the README quotes, one after the other: ``python -m bench``; some of them:
``python -m bench sweep`` (core, emulator, gcs, sweep); one of them with its own options:
``python -m bench gcs --sizes 8 64 --json gcs.json`` (everything from the first ``-`` on goes to
the chosen benchmark; ``python -m bench gcs --help`` lists its options).

Each part prints its own figures; run them in one go so they are measured on the same machine
state (these 2-core machines are noisy: compare figures from the same run). Each runs in the
caller's working directory, so a relative ``--json FILE`` lands where it was asked for.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
PARTS = ("core", "emulator", "gcs", "sweep")


def main(argv: list[str]) -> int:
    split = next((k for k, arg in enumerate(argv) if arg.startswith("-")), len(argv))
    chosen, options = argv[:split] or list(PARTS), argv[split:]
    unknown = [c for c in chosen if c not in PARTS]
    if unknown:
        print(f"unknown benchmark {unknown[0]!r}: expected one of {', '.join(PARTS)}")
        return 2
    if options and len(chosen) != 1:
        print(f"options {' '.join(options)!r} are for one benchmark: python -m bench NAME OPTIONS")
        return 2
    status = 0
    for part in chosen:
        print(f"== bench/{part}.py", flush=True)
        status |= subprocess.run(
            [sys.executable, str(HERE / f"{part}.py"), *options], check=False
        ).returncode
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
