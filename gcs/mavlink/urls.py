"""Connection URLs in MAVSDK's spellings, and the one error a user's URL or key file gives.

* ``udpin://HOST:PORT`` listens; ``udpout://HOST:PORT`` sends to a fixed remote.
* ``tcpout://HOST:PORT`` (also MAVSDK's legacy ``tcp://HOST:PORT``) is a TCP client,
  ``tcpin://HOST:PORT`` a TCP server for one peer at a time.
* ``serial:///dev/DEVICE[:BAUD]`` (``serial_flowcontrol://`` for RTS/CTS) is a serial port;
  ``serial://COM3[:BAUD]`` on Windows (MAVSDK's spelling there).

Nothing here imports pyserial at import time: it is imported when a serial URL is parsed (its
list of standard baud rates) and opened (:mod:`gcs.mavlink.carriers`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

HOST_SCHEMES = ("udpin", "udpout", "tcpin", "tcpout")
SERIAL_SCHEMES = ("serial", "serial_flowcontrol")
SCHEMES = (*HOST_SCHEMES, *SERIAL_SCHEMES)
LEGACY_SCHEMES = {"tcp": "tcpout"}  # MAVSDK's deprecated tcp:// is its TCP client
DEFAULT_BAUD = 57600  # SiK telemetry radios and PX4's TELEM ports out of the box
EXPECTED_URLS = (
    "udpin://HOST:PORT, udpout://HOST:PORT, tcpin://HOST:PORT, tcpout://HOST:PORT "
    "or serial:///dev/DEVICE[:BAUD] (serial://COMn[:BAUD] on Windows)"
)
WINDOWS_PORT = re.compile(r"COM[1-9][0-9]*", re.IGNORECASE)  # COM1, COM12: no path, no slashes


class LinkError(ValueError):
    """A connection URL or key file the user got wrong (one clear line, no traceback)."""


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection URL: ``scheme://host:port``; for a serial port ``host`` is the
    device's path and ``port`` its baud rate (MAVSDK's ``serial://PATH:BAUD``)."""

    scheme: str
    host: str
    port: int

    @property
    def url(self) -> str:
        return f"{self.scheme}://{self.host}:{self.port}"


def parse_url(url: str) -> Endpoint:
    """A connection URL in MAVSDK's spelling -> :class:`Endpoint` (see the module docstring)."""
    scheme, sep, rest = url.partition("://")
    scheme = LEGACY_SCHEMES.get(scheme, scheme)
    if not sep or scheme not in SCHEMES:
        raise LinkError(f"connection {url!r}: expected {EXPECTED_URLS}")
    if scheme in SERIAL_SCHEMES:
        return _parse_serial(url, scheme, rest)
    host, colon, port_text = rest.rpartition(":")
    if not colon or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise LinkError(f"connection {url!r}: expected HOST:PORT with a port in 1..65535")
    if scheme.endswith("out") and host == "0.0.0.0":
        # As MAVSDK says: one can listen on every interface, not send to all of them.
        listen = scheme.replace("out", "in")
        raise LinkError(
            f"connection {url!r}: 0.0.0.0 is for listening ({listen}://0.0.0.0:{port_text}); "
            "give the peer's address"
        )
    return Endpoint(scheme, host, int(port_text))


def _parse_serial(url: str, scheme: str, rest: str) -> Endpoint:
    # The baud is the last ":DIGITS", so device names with colons of their own
    # (/dev/serial/by-path/pci-0000:00:14.0-usb-0:2:1.0-port0) keep them.
    path, colon, baud_text = rest.rpartition(":")
    if not colon or not baud_text.isdigit():
        path, baud_text = rest, str(DEFAULT_BAUD)
    if not (path.startswith("/") and path != "/") and not WINDOWS_PORT.fullmatch(path):
        raise LinkError(
            f"connection {url!r}: expected {scheme}:///dev/DEVICE[:BAUD] (a path) "
            f"or {scheme}://COMn[:BAUD]"
        )
    baud = int(baud_text)
    try:
        from serial import SerialBase  # pyserial: imported for a serial URL, never at import
    except ImportError as exc:
        raise LinkError(f"connection {url!r}: serial ports need pyserial here ({exc})") from None
    # A rate off pyserial's standard list (50 ... 4000000) is most likely a typo (57000): the
    # port would open and read nothing but noise.
    if baud not in SerialBase.BAUDRATES:
        raise LinkError(
            f"connection {url!r}: baud {baud} is not a standard rate "
            "(e.g. 57600, 115200, 460800, 921600)"
        )
    return Endpoint(scheme, path, baud)
