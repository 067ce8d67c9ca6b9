"""Many datagrams per system call: Linux's recvmmsg(2) through ctypes, for a UDP socket that
receives bursts (gcs.mavlink.datagrams switches a socket to it after a burst).

One ``recvfrom`` costs a system call, a 64 KiB bytes object shrunk to size, and an address
tuple built from the kernel's sockaddr. At 254 vehicles a 20 ms period is 513 datagrams with the
minimal streams and 1,880 with PX4's defaults, and the recvfrom loop took a third of the
station's CPU (py-spy, bench gcs). :class:`BurstReader` takes up to :data:`PER_CALL` datagrams
in one ``recvmmsg`` into buffers allocated once, reads their lengths and source addresses from the
kernel's headers as numpy columns, and builds each address tuple once per peer (a cache).

It returns the datagrams copied end to end into one array (a :class:`gcs.mavlink.burst.Burst`),
the same bytes and senders as the recvfrom loop's, datagram for datagram: every slot holds
65,536 bytes, more than a UDP datagram can carry (65,507 over IPv4), so nothing is truncated.
That is 4 MiB a socket for 64 slots, all of it resident where the kernel backs memory with
transparent huge pages (512 slots were 32 MiB, measured); the system call's own cost is small
beside the kernel's work per datagram, so 64 a call lose little. An ICMP error pending on
the socket (a send to a port nobody listens on) raises ConnectionRefusedError, as recvfrom does.

Linux and IPv4 only (:func:`available`); elsewhere the recvfrom loop stays. The layout is
64-bit little-endian Linux's (``struct mmsghdr``: a 56-byte ``struct msghdr`` then
``msg_len``; glibc's and musl's agree there), so other hosts keep recvfrom too.
"""

from __future__ import annotations

import ctypes
import errno
import os
import socket
import struct
import sys
from collections.abc import Callable

import numpy as np

from gcs.mavlink.burst import Addr, Burst, gather

SLOT = 65536  # bytes per datagram: more than UDP carries, so recvmmsg never truncates
PER_CALL = 64  # datagrams per recvmmsg: SLOT * PER_CALL bytes of buffers, 4 MiB
MAX_ADDRESSES = 4096  # address tuples cached; a flood from more ports starts the cache afresh

# struct mmsghdr on 64-bit little-endian Linux (gcs.mavlink.sendmmsg's too): struct msghdr
# (name, namelen, iov, iovlen, control, controllen, flags; the last three stay zero) then the
# datagram's length.
MMSGHDR = np.dtype(
    {
        "names": ["name", "namelen", "iov", "iovlen", "msg_len"],
        "formats": ["<u8", "<u4", "<u8", "<u8", "<u4"],
        "offsets": [0, 8, 16, 24, 56],
        "itemsize": 64,
    }
)
SOCKADDR_IN = 16  # sizeof(struct sockaddr_in)


def libc_mmsg(name: str) -> Callable[..., int] | None:
    """libc's ``recvmmsg`` or ``sendmmsg``, on a 64-bit little-endian Linux (the layout of
    :data:`MMSGHDR`); None elsewhere. recvmmsg's last argument, a timeout, is passed None."""
    if not sys.platform.startswith("linux") or ctypes.sizeof(ctypes.c_void_p) != 8:
        return None
    if sys.byteorder != "little":
        return None
    try:
        call = getattr(ctypes.CDLL(None, use_errno=True), name)
    except (OSError, AttributeError):
        return None
    timeout = [ctypes.c_void_p] if name == "recvmmsg" else []
    call.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_uint, ctypes.c_int, *timeout]
    call.restype = ctypes.c_int
    return call


_recvmmsg = libc_mmsg("recvmmsg")


def available(sock: socket.socket) -> bool:
    """Whether :class:`BurstReader` can read ``sock`` (Linux, an IPv4 UDP socket)."""
    return _recvmmsg is not None and sock.family == socket.AF_INET


class BurstReader:
    """Up to :data:`PER_CALL` datagrams of one IPv4 UDP socket per :meth:`read`."""

    def __init__(self, sock: socket.socket) -> None:
        assert available(sock), "recvmmsg needs Linux and an IPv4 socket"
        self.sock = sock  # its descriptor read at each call: -1 once closed, never reused
        batch = PER_CALL
        self._data = np.zeros(batch * SLOT, dtype=np.uint8)  # calloc: pages resident on use
        self._names = np.zeros((batch, SOCKADDR_IN), dtype=np.uint8)
        # family, port and address: the first 8 bytes of a sockaddr_in, as one key
        self._keys = self._names.view("<u8")[:, 0]
        self._iov = np.zeros((batch, 2), dtype=np.uint64)  # struct iovec: base, length
        self._iov[:, 0] = self._data.ctypes.data + np.arange(batch, dtype=np.uint64) * SLOT
        self._iov[:, 1] = SLOT
        self._headers = np.zeros(batch, dtype=MMSGHDR)
        self._headers["name"] = (
            self._names.ctypes.data + np.arange(batch, dtype=np.uint64) * SOCKADDR_IN
        )
        self._headers["namelen"] = SOCKADDR_IN
        self._headers["iov"] = (
            self._iov.ctypes.data + np.arange(batch, dtype=np.uint64) * self._iov.strides[0]
        )
        self._headers["iovlen"] = 1
        self._at = self._headers.ctypes.data
        self._addresses: dict[int, Addr] = {}

    def read(self, limit: int) -> Burst | None:
        """What the socket holds now, in order, up to ``limit`` (at most PER_CALL) datagrams,
        gathered end to end (:func:`gcs.mavlink.burst.gather`, one compiled copy); None if
        nothing. ConnectionRefusedError / ConnectionResetError for a pending ICMP error, OSError
        for any other failure, as recvfrom raises them."""
        assert _recvmmsg is not None
        n = _recvmmsg(self.sock.fileno(), self._at, min(limit, PER_CALL), socket.MSG_DONTWAIT, None)
        if n < 0:
            code = ctypes.get_errno()
            if code in (errno.EAGAIN, errno.EWOULDBLOCK):
                return None
            raise OSError(code, os.strerror(code))  # Connection{Refused,Reset}Error by errno
        headers = self._headers[:n]
        lengths = headers["msg_len"].astype(np.int64)
        headers["namelen"] = SOCKADDR_IN  # the kernel wrote each one's length there
        addresses, known = self._addresses, self._addresses.get
        if len(addresses) > MAX_ADDRESSES:
            addresses.clear()
        addrs = [known(key) or self._address(key) for key in self._keys[:n].tolist()]
        return gather(self._data, SLOT, lengths, addrs)

    def _address(self, key: int) -> Addr:
        """(host, port) of a sockaddr_in's first 8 bytes as one little-endian integer."""
        raw = struct.pack("<Q", key)
        addr = (socket.inet_ntoa(raw[4:8]), int.from_bytes(raw[2:4], "big"))
        self._addresses[key] = addr
        return addr
