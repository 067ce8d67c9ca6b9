"""The datagrams a socket read at once, end to end in one byte array, each with its sender.

A UDP socket hands its owner one :class:`Burst` per wake-up or paced read
(gcs.mavlink.datagrams). The compiled decoder (gcs.mavlink.fastcodec.decode_datagrams) and the
tlog (gcs.mavlink.codec.Tlog.write_spans) read the array where it lies, so a datagram of a
healthy link never becomes a Python object of its own: at 254 vehicles with PX4's streams a
period is about 1,900 datagrams, and a bytes object per datagram, built by the reader and joined
again by the decoder, was a tenth of the station's CPU (py-spy, bench gcs). A consumer that takes
datagrams one by one iterates the burst: ``(data, addr)`` pairs, as a recvfrom loop gives them.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

from gcs.core.jit import jit

Addr = tuple[str, int]

_EMPTY = np.zeros(0, dtype=np.uint8)
_EMPTY.setflags(write=False)


class Burst:
    """Datagram ``d`` is ``data[ends[d - 1]:ends[d]]`` (from 0 for the first), from ``addrs[d]``.

    A burst read one datagram at a time (:meth:`of`) keeps its pairs and joins them only when
    :attr:`data` is first asked for: a consumer that iterates it pays no copy."""

    __slots__ = ("_data", "_ends", "_pairs", "addrs")

    def __init__(self, data: np.ndarray, ends: np.ndarray, addrs: list[Addr]) -> None:
        assert len(ends) == len(addrs), "a burst needs one address per datagram"
        self._data: np.ndarray | None = readonly(data)
        self._ends: np.ndarray | None = ends
        self._pairs: Sequence[tuple[bytes, Addr]] | None = None
        self.addrs = addrs

    @classmethod
    def of(cls, datagrams: Sequence[tuple[bytes, Addr]]) -> Burst:
        """The burst of ``(data, addr)`` pairs read one by one (recvfrom)."""
        burst = cls.__new__(cls)
        burst._data = burst._ends = None
        burst._pairs, burst.addrs = datagrams, [addr for _, addr in datagrams]
        return burst

    @classmethod
    def joined(cls, parts: Sequence[Burst]) -> Burst:
        """The bursts one after the other, as one."""
        if len(parts) == 1:
            return parts[0]
        if not parts:
            return cls(_EMPTY, np.zeros(0, dtype=np.int64), [])
        shift = np.cumsum([0] + [len(part.data) for part in parts[:-1]])
        ends = np.concatenate([part.ends + at for part, at in zip(parts, shift, strict=True)])
        addrs: list[Addr] = []
        for part in parts:
            addrs += part.addrs  # one C-level extend a part, not a Python step a datagram
        return cls(np.concatenate([part.data for part in parts]), ends, addrs)

    @staticmethod
    def warm_up() -> None:
        """Compile the gathering copy (:func:`spans`) now (seconds on a cold cache), not at a
        socket's first burst, on a vehicle's time."""
        none = np.zeros(0, dtype=np.int64)
        spans(_EMPTY, none, none, _EMPTY)
        spans(readonly(_EMPTY), none, none, readonly(_EMPTY))  # the tlog's (Tlog.write_spans)

    @property
    def data(self) -> np.ndarray:
        """Every datagram's bytes, end to end (uint8)."""
        return self._joined()[0]

    @property
    def ends(self) -> np.ndarray:
        """Where each datagram ends in :attr:`data` (int64)."""
        return self._joined()[1]

    def _joined(self) -> tuple[np.ndarray, np.ndarray]:
        if self._data is None or self._ends is None:
            pairs = self._pairs or ()
            joined = b"".join(data for data, _ in pairs)
            self._data = np.frombuffer(joined, dtype=np.uint8) if joined else _EMPTY
            self._ends = np.cumsum(np.fromiter((len(d) for d, _ in pairs), np.int64, len(pairs)))
        return self._data, self._ends

    def span(self, start: int, stop: int) -> bytes:
        """``data[start:stop]`` as bytes: a frame, or a datagram, to hand to pymavlink."""
        return self.data[start:stop].tobytes()

    def __len__(self) -> int:
        return len(self.addrs)

    def __getitem__(self, d: int) -> tuple[bytes, Addr]:
        if self._pairs is not None:
            return self._pairs[d]
        d = range(len(self))[d]  # a negative index from the end, IndexError past it
        stop = int(self.ends[d])
        start = int(self.ends[d - 1]) if d > 0 else 0
        return self.span(start, stop), self.addrs[d]

    def __iter__(self) -> Iterator[tuple[bytes, Addr]]:
        if self._pairs is not None:
            yield from self._pairs
            return
        data = self.data.tobytes()
        start = 0
        for stop, addr in zip(self.ends.tolist(), self.addrs, strict=True):
            yield data[start:stop], addr
            start = stop


def split(data: bytes, ends: list[int]) -> list[bytes]:
    """The datagrams ``data[ends[k-1]:ends[k]]`` (end to end, as gcs.mavlink.packer frames
    them), one bytes object each."""
    return [data[start:end] for start, end in zip([0, *ends], ends, strict=False)]


def gather(slots: np.ndarray, slot: int, lengths: np.ndarray, addrs: list[Addr]) -> Burst:
    """The burst of datagram ``k`` in ``slots[k * slot:][:lengths[k]]`` (recvmmsg's buffers)."""
    starts = np.arange(len(lengths), dtype=np.int64) * slot
    return Burst(spans(readonly(slots), starts, lengths, _EMPTY), np.cumsum(lengths), addrs)


def readonly(array: np.ndarray) -> np.ndarray:
    """A read-only view: every array the compiled code reads is typed alike (numba compiles a
    function once per type, and read-only is part of the type)."""
    if not array.flags.writeable:
        return array
    view = array.view()
    view.setflags(write=False)
    return view


@jit
def spans(
    data: np.ndarray, starts: np.ndarray, lengths: np.ndarray, prefix: np.ndarray
) -> np.ndarray:
    """``prefix`` then ``data[starts[k]:][:lengths[k]]``, for each k, end to end (uint8): one
    compiled copy, where bytes slices cost a Python object each."""
    width = prefix.shape[0]
    out = np.empty(lengths.sum() + width * lengths.shape[0], dtype=np.uint8)
    at = 0
    for k in range(lengths.shape[0]):
        out[at : at + width] = prefix
        at += width
        out[at : at + lengths[k]] = data[starts[k] : starts[k] + lengths[k]]
        at += lengths[k]
    return out
