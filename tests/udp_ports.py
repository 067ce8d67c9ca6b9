"""Free ports on 127.0.0.1 for tests that run emulators, relays and ground stations side by side."""

from __future__ import annotations

import socket


def free_ports(count: int, kind: socket.SocketKind = socket.SOCK_DGRAM) -> int:
    """A base port with ``count`` consecutive free UDP (or, with ``kind=SOCK_STREAM``, TCP) ports
    on 127.0.0.1.

    The base comes from the kernel's ephemeral allocator, so successive calls (a vehicle block,
    then a ground-station block) land on different ports.
    """
    for _ in range(100):
        with socket.socket(socket.AF_INET, kind) as probe:
            probe.bind(("127.0.0.1", 0))
            base = int(probe.getsockname()[1])
        if base + count >= 65000:
            continue
        socks = []
        try:
            for k in range(count):
                s = socket.socket(socket.AF_INET, kind)
                socks.append(s)
                s.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError(f"no free block of {kind.name} ports on 127.0.0.1")


def free_udp_ports(count: int) -> int:
    """A base port with ``count`` consecutive free UDP ports on 127.0.0.1."""
    return free_ports(count, socket.SOCK_DGRAM)


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on (a server may take it, a client dial it
    and be refused)."""
    return free_ports(1, socket.SOCK_STREAM)
