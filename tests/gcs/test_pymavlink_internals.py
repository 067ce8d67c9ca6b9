"""What gcs/mavlink/codec.py relies on inside pymavlink, checked against the installed pymavlink.

The codec reaches past pymavlink's documented surface: it keeps one parser per peer and resets
its parse buffer (``buf``, ``buf_index``, ``expected_length``), replaces one object's
``check_signature`` to compare the signature before the replay window, counts the sequence
number itself around ``MAVLink_message.pack``, and tells rejections apart by
``MAVLink_bad_data.reason`` text and ``MAVLink_unknown``. pyproject.toml pins pymavlink to the
version these tests passed on; before widening the pin, run them on the new version: each
failure names what changed.
"""

from __future__ import annotations

import hashlib
import hmac
import inspect
import tomllib
from collections.abc import Callable
from importlib.metadata import version
from pathlib import Path
from typing import Any

from packaging.requirements import Requirement
from pymavlink.dialects.v20 import common as mavlink

from gcs.mavlink.codec import BAD_SIGNATURE, PeerCodec

REPO = Path(__file__).resolve().parents[2]
PYMAVLINK = version("pymavlink")
KEY = bytes(range(32))

# (where, what the codec calls it with): the parameters of each method, in order.
METHODS: dict[str, tuple[Any, list[str]]] = {
    "MAVLink(file, srcSystem, srcComponent)": (
        mavlink.MAVLink.__init__,
        ["self", "file", "srcSystem", "srcComponent"],
    ),
    "MAVLink.parse_buffer(s)": (mavlink.MAVLink.parse_buffer, ["self", "s"]),
    "MAVLink.buf_len()": (mavlink.MAVLink.buf_len, ["self"]),
    "MAVLink.check_signature(msgbuf, srcSystem, srcComponent)": (
        mavlink.MAVLink.check_signature,
        ["self", "msgbuf", "srcSystem", "srcComponent"],
    ),
    "MAVLink_message.pack(mav)": (mavlink.MAVLink_message.pack, ["self", "mav"]),
    "MAVLink_message.get_msgbuf()": (mavlink.MAVLink_message.get_msgbuf, ["self"]),
    "MAVLink_message.get_signed()": (mavlink.MAVLink_message.get_signed, ["self"]),
    "MAVLink_bad_data(data, reason)": (
        mavlink.MAVLink_bad_data.__init__,
        ["self", "data", "reason"],
    ),
    "MAVLink_unknown(msgid, data)": (mavlink.MAVLink_unknown.__init__, ["self", "msgid", "data"]),
}

# Attributes of a fresh MAVLink object and of its signing state, with the type the codec uses.
ATTRIBUTES: dict[str, type] = {
    "buf": bytearray,
    "buf_index": int,
    "expected_length": int,
    "seq": int,
    "robust_parsing": bool,
    "signing": object,
}
SIGNING_ATTRIBUTES = (
    "secret_key",
    "sign_outgoing",
    "timestamp",
    "allow_unsigned_callback",
    "link_id",
)
CONSTANTS = {"PROTOCOL_MARKER_V2": 0xFD, "MAVLINK_IFLAG_SIGNED": 0x01, "HEADER_LEN_V1": 6}


def changed(problems: list[str]) -> str:
    return f"pymavlink {PYMAVLINK} changed what gcs/mavlink/codec.py relies on:\n  " + "\n  ".join(
        problems
    )


def heartbeat() -> mavlink.MAVLink_message:
    return mavlink.MAVLink_heartbeat_message(2, 12, 0x1D, 0, 3, 3)


def signed_packet(key: bytes, timestamp: int) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = timestamp
    return bytes(heartbeat().pack(mav))


def test_the_pin_holds_the_installed_pymavlink() -> None:
    """pyproject.toml's pin is the version these tests run on."""
    project = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
    (pin,) = [
        Requirement(r) for r in project["project"]["dependencies"] if r.startswith("pymavlink")
    ]
    assert pin.specifier.contains(PYMAVLINK), (
        f"pymavlink {PYMAVLINK} is installed but pyproject.toml pins {pin}"
    )
    assert len(list(pin.specifier)) == 1 and next(iter(pin.specifier)).operator == "==", (
        f"{pin}: pin pymavlink to the version tests/gcs/test_pymavlink_internals.py passed on"
    )


def test_the_methods_the_codec_calls_keep_their_parameters() -> None:
    problems = []
    for name, (method, expected) in METHODS.items():
        params = list(inspect.signature(method).parameters)
        if params[: len(expected)] != expected:
            problems.append(f"{name}: parameters are now {params}")
        extra = [
            p
            for p in list(inspect.signature(method).parameters.values())[len(expected) :]
            if p.default is inspect.Parameter.empty
        ]
        if extra:
            problems.append(f"{name}: new required parameters {[p.name for p in extra]}")
    assert not problems, changed(problems)


def test_the_state_the_codec_resets_and_reads_is_there() -> None:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    problems = [
        f"MAVLink().{name} is {type(getattr(mav, name, None)).__name__}, expected {kind.__name__}"
        for name, kind in ATTRIBUTES.items()
        if not isinstance(getattr(mav, name, None), kind)
    ]
    problems += [
        f"MAVLink().signing.{name} is gone"
        for name in SIGNING_ATTRIBUTES
        if not hasattr(getattr(mav, "signing", None), name)
    ]
    problems += [
        f"mavlink.{name} is {getattr(mavlink, name, None)!r}, expected {value!r}"
        for name, value in CONSTANTS.items()
        if getattr(mavlink, name, None) != value
    ]
    if getattr(mav, "expected_length", None) != mavlink.HEADER_LEN_V1 + 2:
        problems.append(
            f"a fresh parser expects {getattr(mav, 'expected_length', None)} bytes, "
            f"PeerCodec.reset() sets HEADER_LEN_V1 + 2 = {mavlink.HEADER_LEN_V1 + 2}"
        )
    assert not problems, changed(problems)


def test_a_split_packet_waits_in_the_buffer_and_reset_forgets_it() -> None:
    """``pending`` reads buf_len(); ``reset()`` rewrites buf, buf_index and expected_length."""
    packet = bytes(heartbeat().pack(mavlink.MAVLink(None, srcSystem=1, srcComponent=1)))
    codec = PeerCodec(255, 190, stream=True)
    assert codec.decode(packet[:7]) == ([], [])
    assert codec.pending == 7, changed(
        [f"buf_len() is {codec.pending} after 7 of a packet's bytes"]
    )
    codec.reset()
    assert codec.pending == 0, changed(["buf_len() is not 0 once buf and buf_index are reset"])
    messages, errors = codec.decode(packet)
    assert errors == [] and [m.get_type() for m in messages] == ["HEARTBEAT"], changed(
        [f"after a reset a whole packet parses as {messages}, {errors}"]
    )


def test_pack_leaves_the_sequence_number_to_the_codec() -> None:
    """PeerCodec.encode counts ``mav.seq`` itself: pack() must not count it too."""
    codec = PeerCodec(255, 190)
    parser = mavlink.MAVLink(None)
    seqs = [parser.parse_buffer(codec.encode(heartbeat()))[0].get_seq() for _ in range(3)]
    assert seqs == [0, 1, 2], changed([f"three packets from one codec carry sequence {seqs}"])


def test_the_signature_check_is_the_objects_own_and_its_verdict_is_read() -> None:
    """PeerCodec replaces ``check_signature`` on its own MAVLink object: pymavlink must look it
    up on the object at parse time, call it positionally, and report a refusal as
    MAVLink_bad_data with the reason BAD_SIGNATURE."""
    codec = PeerCodec(255, 190, KEY, stream=False)
    ours: Callable[..., bool] = codec.mav.check_signature
    calls: list[tuple[Any, ...]] = []

    def spy(*args: Any) -> bool:
        calls.append(args)
        return ours(*args)

    codec.mav.check_signature = spy
    now = codec.mav.signing.timestamp
    messages, errors = codec.decode(signed_packet(KEY, now + 1))
    problems = []
    if len(calls) != 1:
        problems.append(f"check_signature looked up on the object {len(calls)} times, not once")
    if [m.get_type() for m in messages] != ["HEARTBEAT"] or errors:
        problems.append(f"a correctly signed packet gave {messages}, {errors}")
    _, errors = codec.decode(signed_packet(b"\x5a" * 32, now + 2))
    if errors != [BAD_SIGNATURE]:
        problems.append(f"a packet signed with another key gave {errors}, not [{BAD_SIGNATURE!r}]")
    assert not problems, changed(problems)


def test_the_signature_is_mavlinks_hmac() -> None:
    """signature_first recomputes the signature as MAVLink 2 defines it (first 6 bytes of
    SHA-256 over key + packet without its signature)."""
    packet = signed_packet(KEY, 1)
    expected = hashlib.sha256(KEY + packet[:-6]).digest()[:6]
    assert hmac.compare_digest(expected, packet[-6:]), changed(
        ["a signed packet's last 6 bytes are not sha256(key + packet[:-6])[:6]"]
    )


def test_an_unknown_message_id_comes_back_as_mavlink_unknown() -> None:
    """Ids without a definition come back as MAVLink_unknown (the codec refuses them while a key
    is set, since pymavlink does not check their signature)."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.robust_parsing = True
    packet = bytearray(heartbeat().pack(mav))
    packet[7:10] = (60000).to_bytes(3, "little")  # no such message; the CRC cannot be checked
    parsed = mav.parse_buffer(bytes(packet)) or []
    kinds = [type(m).__name__ for m in parsed]
    assert kinds == ["MAVLink_unknown"], changed([f"an unknown message id parses as {kinds}"])


def test_resequence_gives_the_bytes_encode_gives() -> None:
    """PeerCodec.resequence rewrites a packed message's sequence number and checksum (the MAVLink
    2 header layout, ``x25crc`` and the message's ``crc_extra``): byte for byte what packing it
    anew with the second codec gives, for messages of every length."""
    first, second, reference = (PeerCodec(7, 1) for _ in range(3))
    for _ in range(5):
        first.encode(heartbeat())  # the two codecs' sequence numbers differ
    messages = [
        heartbeat(),
        mavlink.MAVLink_attitude_message(1234, 0.1, -0.2, 3.0, 0.0, 0.0, 0.5),
        mavlink.MAVLink_statustext_message(6, b"Takeoff detected\t", 0, 0),
    ]
    for _ in range(300):  # past a sequence number wrap
        for msg in messages:
            assert second.resequence(msg, first.encode(msg)) == reference.encode(msg)
