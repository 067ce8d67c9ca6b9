"""gcs.mavlink.burst: a burst is its datagrams however it was read (one by one, gathered from
recvmmsg's slots, joined from parts), and the tlog writes a burst's frames where they lie as it
writes them one by one."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.core import jit
from gcs.mavlink.burst import Burst, gather
from gcs.mavlink.codec import Tlog

PEERS = [("127.0.0.1", 14540), ("127.0.0.2", 9), ("10.0.0.7", 14541)]
datagrams = st.lists(
    st.tuples(st.binary(max_size=300), st.sampled_from(PEERS)),
    max_size=40,
)


@settings(max_examples=200, deadline=None)
@given(datagrams, st.integers(1, 5))
def test_a_burst_is_its_datagrams_however_it_was_read(
    pairs: list[tuple[bytes, tuple[str, int]]], cut: int
) -> None:
    slot = 512
    slots = np.zeros(max(len(pairs), 1) * slot, dtype=np.uint8)
    for k, (data, _) in enumerate(pairs):
        slots[k * slot : k * slot + len(data)] = np.frombuffer(data, dtype=np.uint8)
    lengths = np.array([len(data) for data, _ in pairs], dtype=np.int64)
    read = {
        "one by one": Burst.of(pairs),
        "gathered": gather(slots, slot, lengths, [addr for _, addr in pairs]),
        "joined": Burst.joined([Burst.of(pairs[i : i + cut]) for i in range(0, len(pairs), cut)]),
    }
    for how, burst in read.items():
        assert len(burst) == len(pairs), how
        assert list(burst) == pairs, how
        assert [burst[d] for d in range(len(pairs))] == pairs, how
        assert [burst[d - len(pairs)] for d in range(len(pairs))] == pairs, how
        assert burst.data.tobytes() == b"".join(data for data, _ in pairs), how
        assert not burst.data.flags.writeable, how  # one type for the compiled readers
        ends = burst.ends.tolist()
        spans = zip([0, *ends][: len(ends)], ends, strict=True)
        assert [burst.span(a, b) for a, b in spans] == [data for data, _ in pairs], how


def test_the_tlog_writes_a_burst_s_frames_as_it_writes_them_one_by_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(time, "time", lambda: 1766500000.123456)  # one stamp for both files
    rng = np.random.default_rng(3)
    frames = [rng.bytes(int(n)) for n in rng.integers(0, 280, 50)]
    gaps = [rng.bytes(int(n)) for n in rng.integers(0, 20, 50)]  # bytes no frame holds
    data = b"".join(gap + frame for gap, frame in zip(gaps, frames, strict=True))
    lengths = np.array([len(f) for f in frames], dtype=np.int64)
    starts = np.cumsum([len(g) for g in gaps]) + np.cumsum(lengths) - lengths
    one_by_one, spans = Tlog(tmp_path / "a.tlog"), Tlog(tmp_path / "b.tlog")
    one_by_one.write_all(frames)
    spans.write_spans(np.frombuffer(data, dtype=np.uint8), starts, lengths)
    one_by_one.close()
    spans.close()
    assert (tmp_path / "b.tlog").read_bytes() == (tmp_path / "a.tlog").read_bytes()
    assert spans.packets == one_by_one.packets == 50


@pytest.mark.skipif(not jit.ENABLED, reason="FORMATION_NO_JIT=1: nothing is compiled")
def test_warm_up_compiles_the_signatures_that_bursts_use() -> None:
    """numba compiles a function once per argument type, and a read-only array is a type of
    its own: after the warm-ups a link and a socket run when they open, decoding a burst read
    either way, gathering recvmmsg's slots and writing a tlog compile nothing more (a cold
    cache would stall the event loop for seconds at the first burst)."""
    code = """
import numpy as np, tempfile, pathlib
from gcs.mavlink import burst, fastcodec
from gcs.mavlink.codec import Tlog
fastcodec.warm_up()
burst.Burst.warm_up()
kernels = (fastcodec._decode_datagrams, burst.spans)
warm = [len(k.signatures) for k in kernels]
one_by_one = burst.Burst.of([(b"\\xfd\\x01", ("127.0.0.1", 1))])
gathered = burst.gather(np.zeros(128, np.uint8), 64, np.array([2, 0]), [("h", 1), ("h", 2)])
with tempfile.TemporaryDirectory() as d:
    tlog = Tlog(pathlib.Path(d) / "t.tlog")
    for b in (one_by_one, gathered):
        found = fastcodec.decode_datagrams(b.data, b.ends)
        tlog.write_spans(b.data, found.frames.offset, found.frames.length)
    tlog.close()
assert [len(k.signatures) for k in kernels] == warm, [k.signatures for k in kernels]
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
