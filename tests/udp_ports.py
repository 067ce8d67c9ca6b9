"""Free UDP ports on 127.0.0.1 for tests that run emulators and ground stations side by side."""

from __future__ import annotations

import socket


def free_udp_ports(count: int) -> int:
    """A base port with ``count`` consecutive free UDP ports on 127.0.0.1.

    The base comes from the kernel's ephemeral allocator, so successive calls (a vehicle block,
    then a ground-station block) land on different ports.
    """
    for _ in range(100):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind(("127.0.0.1", 0))
            base = int(probe.getsockname()[1])
        if base + count >= 65000:
            continue
        socks = []
        try:
            for k in range(count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free block of UDP ports on 127.0.0.1")
