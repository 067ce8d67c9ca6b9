"""Many datagrams to one address per system call: Linux's sendmmsg(2) through ctypes, for the
station's setpoints (gcs.mavlink.datagrams sends a batch of :data:`SEND_BURST` or more with it).

At 254 vehicles the station sends a setpoint to each every 20 ms, all through one socket to
one MAVLink router or emulator port; a ``sendto`` per datagram is a system call, an address
parsed and a Python loop turn each: 254 of them took 1.16 ms, one ``sendmmsg`` 0.77 ms, and
64 0.30 and 0.22 ms (``python bench/gcs.py --sends --sizes 8 16 64 254``; what is left is
mostly the kernel's own work, which on 127.0.0.1 includes delivering to the receiver). At 16
datagrams the two cost the same, so smaller batches keep the loop.

:class:`BurstWriter` takes the frames end to end as :func:`gcs.mavlink.packer.frames` makes
them and points one ``struct iovec`` a datagram into that buffer (no copy); the headers are
allocated once. The same datagrams go, in order, as by ``sendto`` of each: a full kernel buffer
(EAGAIN) ends the batch there, as on the wire; an error reported on the first datagram of a
call (mostly the ICMP "port unreachable" of an earlier one: nobody listening) is counted
against it and the rest still go. Linux reports an error that comes after the first datagram
of a call only as a shorter count, and the next call goes on from there, so fewer errors are
counted than a ``sendto`` loop counts (one a call where the loop, to a closed port, counts
every other datagram): the count says someone is not listening, not how often.

Linux and IPv4 only (:func:`available`, the layout of :data:`gcs.mavlink.recvmmsg.MMSGHDR`);
elsewhere, and for a host name that is not a dotted address, the loop stays.
"""

from __future__ import annotations

import ctypes
import errno
import socket

import numpy as np

from gcs.mavlink.burst import Addr
from gcs.mavlink.recvmmsg import MMSGHDR, SOCKADDR_IN, libc_mmsg

SEND_BURST = 16  # datagrams from which sendmmsg sends (bench gcs --sends: the same cost at 16)
PER_CALL = 1024  # the kernel's limit on messages per call (UIO_MAXIOV)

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
        assert _sendmmsg is not None
        base = np.frombuffer(data, dtype=np.uint8).ctypes.data
        bounds = np.array([0, *ends], dtype=np.uint64)
        went, errors, total = 0, 0, len(ends)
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
