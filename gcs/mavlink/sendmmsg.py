"""Many datagrams to one address per system call, for the station's setpoints
(gcs.mavlink.datagrams sends a batch with a :class:`BurstWriter` from :attr:`BurstWriter.burst`
datagrams on): Linux's UDP segmentation offload (GSO), else sendmmsg(2) through ctypes.

At 254 vehicles the station sends a setpoint to each every 20 ms, all through one socket to
one MAVLink router or emulator port. A ``sendto`` per datagram is a system call, an address
parsed and a Python loop turn each, and the kernel's whole path (routing, the device, on
127.0.0.1 the delivery to the receiver) once a datagram: 254 of them took 1.70 ms.

* **Segments** (Linux 4.18 on): runs of equal-sized datagrams, up to :data:`MAX_SEGMENTS`, go
  as one ``sendmsg`` of their bytes end to end with a ``UDP_SEGMENT`` control message giving
  the size; the kernel cuts them into the same datagrams, once, at the device or (on
  127.0.0.1) at the receiving socket, which reads each as its own datagram. A tick's setpoints
  are one message type, all the same length but for MAVLink 2's trimmed trailing zeros, so a
  batch is one run or a few: 254 setpoints in 0.25 ms, against 1.70 ms by ``sendto`` and
  1.11 ms by sendmmsg (``python bench/gcs.py --sends --sizes 4 8 16 64 254``, docs/
  architecture.md). A datagram alone in its run, or larger than :data:`MAX_SEGMENT_SIZE`
  (what any IPv4 path carries whole, so a segment never exceeds the device's MTU), goes by a
  plain ``sendmsg``. A kernel before 4.18 ignores a SOL_UDP control message (it would send a
  run as one datagram), so the writer asks the socket for ``UDP_SEGMENT`` first and segments
  only where the kernel knows it; a send the kernel refuses (:data:`REFUSALS`: a route whose
  device cannot checksum segments answers EIO) turns segments off for the socket for good,
  and sendmmsg sends the rest. Any other error is counted against the run, as the loop counts
  it against a datagram.
* **sendmmsg**: one ``struct iovec`` a datagram pointing into the frames' buffer (no copy),
  the headers allocated once, up to :data:`PER_CALL` a call: it saves the loop, not the
  kernel's path; at 16 datagrams it costs what the loop does, so it sends from
  :data:`SEND_BURST`.

The same datagrams go, in order, as by ``sendto`` of each: a full kernel buffer (EAGAIN) ends
the batch there, as on the wire. An ICMP error (the "port unreachable" of an earlier datagram:
nobody listening) is told on one call: sendmmsg counts it against that call's first datagram
and goes on from the next; a run of segments is counted one error and sent again, once. Linux
reports an error that comes after a sendmmsg call's first datagram only as a shorter count,
so fewer errors are counted than a ``sendto`` loop counts (one a call where the loop, to a
closed port, counts every other datagram): the count says someone is not listening, not how
often.

Linux and IPv4 only (:func:`available`, the layout of :data:`gcs.mavlink.recvmmsg.MMSGHDR`);
elsewhere, and for a host name that is not a dotted address, the loop stays.
"""

from __future__ import annotations

import ctypes
import errno
import itertools
import operator
import socket
import sys

import numpy as np

from gcs.mavlink.burst import Addr
from gcs.mavlink.recvmmsg import MMSGHDR, SOCKADDR_IN, libc_mmsg

SEND_BURST = 16  # datagrams from which sendmmsg sends (bench gcs --sends: the same cost at 16)
PER_CALL = 1024  # the kernel's limit on messages per call (UIO_MAXIOV)
SEGMENT_BURST = 4  # datagrams from which segments send (bench gcs --sends: 2 lose, 4 win)
UDP_SEGMENT = 103  # linux/udp.h: a send's segment size (a SOL_UDP option and control message)
MAX_SEGMENTS = 64  # UDP_MAX_SEGMENTS from Linux 4.18 (128 from 6.3 on)
MAX_SEGMENT_SIZE = 548  # 576 (the datagram every IPv4 host takes whole) less 28 of headers
# errnos of a send of segments that mean the kernel will not segment on this socket
REFUSALS = frozenset({errno.EINVAL, errno.EIO, errno.ENOPROTOOPT, errno.EOPNOTSUPP})

_sendmmsg = libc_mmsg("sendmmsg")
_UNAIMED = ("", -1)  # no address yet (None is a connected socket's peer)


def available(sock: socket.socket) -> bool:
    """Whether :class:`BurstWriter` can send on ``sock`` (Linux, an IPv4 UDP socket)."""
    return _sendmmsg is not None and sock.family == socket.AF_INET


def sockaddr_in(addr: Addr) -> np.ndarray | None:
    """``struct sockaddr_in`` of a dotted IPv4 address and port; None for anything else (a
    name, an IPv6 address: sendto resolves those)."""
    try:
        host = socket.inet_pton(socket.AF_INET, addr[0])
        port = int(addr[1]).to_bytes(2, "big")
    except (OSError, TypeError, ValueError, OverflowError):
        return None
    raw = socket.AF_INET.to_bytes(2, "little") + port + host
    return np.frombuffer(raw.ljust(SOCKADDR_IN, b"\0"), dtype=np.uint8).copy()


class BurstWriter:
    """Datagrams of one buffer to one address (or a connected socket's peer), many a call."""

    def __init__(self, sock: socket.socket) -> None:
        assert available(sock), "sendmmsg needs Linux and an IPv4 socket"
        self.sock = sock  # its descriptor read at each call: -1 once closed, never reused
        self._headers = np.zeros(PER_CALL, dtype=MMSGHDR)
        self._iov = np.zeros((PER_CALL, 2), dtype=np.uint64)  # struct iovec: base, length
        self._headers["iov"] = (
            self._iov.ctypes.data + np.arange(PER_CALL, dtype=np.uint64) * self._iov.strides[0]
        )
        self._headers["iovlen"] = 1
        self._at = self._headers.ctypes.data
        self._target: Addr | None = _UNAIMED
        self._name = np.zeros(SOCKADDR_IN, dtype=np.uint8)
        # Runs of equal-sized datagrams as segments of one send, where the kernel has the
        # option (a kernel before 4.18 ignores the control message); off for good at a refusal.
        try:
            sock.getsockopt(socket.SOL_UDP, UDP_SEGMENT)
            self.segmenting = True
        except OSError:
            self.segmenting = False

    @property
    def burst(self) -> int:
        """Datagrams from which :meth:`send` beats a ``sendto`` each."""
        return SEGMENT_BURST if self.segmenting else SEND_BURST

    def aim(self, target: Addr | None) -> bool:
        """Send to ``target`` from now on (None: a connected socket's peer); False if it is not
        a dotted IPv4 address (then sendto must send, which resolves names)."""
        if target == self._target:
            return True
        if target is None:
            self._headers["name"], self._headers["namelen"] = 0, 0
        else:
            name = sockaddr_in(target)
            if name is None:
                return False
            self._name[:] = name
            self._headers["name"], self._headers["namelen"] = self._name.ctypes.data, SOCKADDR_IN
        self._target = target
        return True

    def send(self, data: bytes, ends: list[int]) -> tuple[int, int]:
        """The datagrams ``data[ends[k-1]:ends[k]]`` in order to the aimed address: (how many
        went, how many errors were told on one of them), as sendto of each counts them."""
        went = errors = 0
        if self.segmenting and ends:
            went, errors = self._send_segments(data, ends)
            if self.segmenting:
                return went, errors
        went, late = self._send_mmsg(data, ends, went)  # the rest, after a refusal
        return went, errors + late

    def _send_segments(self, data: bytes, ends: list[int]) -> tuple[int, int]:
        """Each run of equal-sized datagrams, :data:`MAX_SEGMENTS` at most, by one sendmsg (a
        datagram alone or over :data:`MAX_SEGMENT_SIZE` by one of its own); at a refusal
        :attr:`segmenting` goes off and the count is of those that went."""
        bounds = [0, *ends]
        sizes = list(map(operator.sub, ends, bounds))
        count = len(sizes)
        if sizes.count(sizes[0]) == count:
            runs = [0, count]  # the common case: a tick's setpoints, all one size
        else:
            runs = [0, *(k for k in range(1, count) if sizes[k] != sizes[k - 1]), count]
        view = memoryview(data)
        target = () if self._target is None else (self._target,)
        went = errors = 0
        for start, stop in itertools.pairwise(runs):
            size = sizes[start]
            alone = stop - start == 1 or not 0 < size <= MAX_SEGMENT_SIZE
            step = 1 if alone else MAX_SEGMENTS
            segment = (socket.SOL_UDP, UDP_SEGMENT, size.to_bytes(2, sys.byteorder))
            control = [] if alone else [segment]
            for at in range(start, stop, step):
                end = min(at + step, stop)
                chunk = view[bounds[at] : bounds[end]]
                try:
                    try:
                        self.sock.sendmsg([chunk], control, 0, *target)
                    except ConnectionRefusedError:
                        errors += 1  # an earlier datagram's ICMP error, told (and cleared) here
                        self.sock.sendmsg([chunk], control, 0, *target)
                except BlockingIOError:
                    return went, errors  # the kernel's buffer is full: as on the wire
                except OSError as exc:
                    if exc.errno in REFUSALS and not alone:
                        self.segmenting = False  # sendmmsg from here on
                        return went, errors
                    errors += 1  # lost, and counted, as the loop counts a datagram it loses
                went += end - at
        return went, errors

    def _send_mmsg(self, data: bytes, ends: list[int], went: int) -> tuple[int, int]:
        """The datagrams from number ``went`` on by sendmmsg: (how many went in all, errors)."""
        assert _sendmmsg is not None
        base = np.frombuffer(data, dtype=np.uint8).ctypes.data
        bounds = np.array([0, *ends], dtype=np.uint64)
        errors, total = 0, len(ends)
        while went < total:
            count = min(total - went, PER_CALL)
            self._iov[:count, 0] = base + bounds[went : went + count]
            self._iov[:count, 1] = np.diff(bounds[went : went + count + 1])
            n = _sendmmsg(self.sock.fileno(), self._at, count, socket.MSG_DONTWAIT)
            if n <= 0:  # -1 and errno (0 never comes for a count of one or more)
                if ctypes.get_errno() in (errno.EAGAIN, errno.EWOULDBLOCK):
                    break  # the kernel's buffer is full: the rest are lost, as on the wire
                errors += 1  # mostly the ICMP error of an earlier datagram, told on this one
                n = 1
            went += n
        return went, errors
