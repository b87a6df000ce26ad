"""Damaged MAVLink frames at the codec: every one is dropped and counted, none escapes
as an exception, and the parser is ready for the next good frame afterwards; and the
udpin peer is only ever a sender the link's owner approves."""

from __future__ import annotations

from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as m

from smz_rover.mavlink.link import MavLink, signing_timestamp_now

KEY = bytes(range(32))
FLUSH = bytes(300)  # longer than any frame: completes whatever a damaged frame started


def make(**kw: Any) -> tuple[MavLink, list[Any]]:
    inbox: list[Any] = []
    link = MavLink(
        "udpin:127.0.0.1:0", source_system=1, source_component=191, on_message=inbox.append, **kw
    )
    return link, inbox


def sample_frames(signed: bool) -> list[bytes]:
    codec = m.MAVLink(None, 1, 1)
    if signed:
        codec.signing.secret_key, codec.signing.sign_outgoing = KEY, True
        codec.signing.timestamp = signing_timestamp_now()  # not a replay of an old stream
    msgs = [
        codec.heartbeat_encode(10, 3, 0, 15, 4),
        codec.local_position_ned_encode(1000, 1.5, -2.0, 0, 0.1, 0.2, 0),
        codec.attitude_encode(1000, 0, 0, 1.0, 0, 0, 0.1),
        codec.obstacle_distance_encode(0, 0, [300] * 72, 5, 5, 1200, 0, 0, 12),
        codec.distance_sensor_encode(1000, 20, 700, 150, 0, 0, 0, 0),
    ]
    return [bytes(msg.pack(codec)) for msg in msgs]


@st.composite
def damaged(draw: st.DrawFn, signed: bool) -> bytes:
    frame = bytearray(draw(st.sampled_from(sample_frames(signed))))
    how = draw(st.sampled_from(["flip", "length", "truncate", "insert", "delete"]))
    if how == "flip":  # a payload, CRC or signature byte (the header is the "length" case)
        i = draw(st.integers(10, len(frame) - 1))
        frame[i] ^= draw(st.integers(1, 255))
    elif how == "length":
        frame[1] = draw(st.integers(0, 255).filter(lambda n: n != frame[1]))
    elif how == "truncate":
        frame = frame[: draw(st.integers(1, len(frame) - 1))]
    elif how == "insert":
        i = draw(st.integers(1, len(frame) - 1))
        frame[i:i] = draw(st.binary(min_size=1, max_size=8))
    else:
        i = draw(st.integers(1, len(frame) - 2))
        del frame[i : i + draw(st.integers(1, 4))]
    return bytes(frame)


def _check(link: MavLink, inbox: list[Any], data: bytes, good: bytes) -> None:
    link._feed(data + FLUSH)
    # A damaged frame can only pass as valid by matching the 16-bit CRC (and then, with
    # signing, the 48-bit signature): hypothesis does not find that in a few hundred.
    assert inbox == [], (data.hex(), inbox)
    assert sum(link.stats.rx_bad.values()) >= 1
    assert link.mav.buf_len() == 0  # the flush left the parser idle
    assert not {"parser_exception", "callback_error"} & set(link.stats.rx_bad)
    link._feed(good)
    assert len(inbox) == 1, "the parser did not recover"


@settings(max_examples=300, deadline=None)
@given(data=damaged(signed=False))
def test_damaged_frames_are_dropped_and_counted(data: bytes) -> None:
    link, inbox = make()
    _check(link, inbox, data, sample_frames(False)[0])


@settings(max_examples=200, deadline=None)
@given(data=damaged(signed=True))
def test_damaged_signed_frames_are_dropped_when_signing_is_required(data: bytes) -> None:
    link, inbox = make(signing_key=KEY, require_signing=True)
    _check(link, inbox, data, sample_frames(True)[0])


def test_udpin_adopts_only_approved_senders() -> None:
    """An intruder's valid frames are delivered (for the owner to ignore and count) but
    never make it the peer: replies keep going to the autopilot."""
    link, inbox = make(accept_peer=lambda msg: msg.get_srcSystem() == 1)
    link._set_up(False)
    autopilot, intruder = ("127.0.0.1", 5760), ("127.0.0.1", 6000)
    ap_codec, gcs_codec = m.MAVLink(None, 1, 1), m.MAVLink(None, 255, 190)
    hb_ap = ap_codec.heartbeat_encode(10, 3, 0, 15, 4).pack(ap_codec)
    hb_gcs = gcs_codec.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs_codec)

    link._feed(hb_gcs, intruder)  # first to speak, but not approved: no peer yet
    assert link._peer is None and not link.connected and len(inbox) == 1
    link._feed(hb_ap, autopilot)
    assert link._peer == autopilot and link.connected
    link._feed(hb_gcs * 3, intruder)
    link._feed(hb_gcs + hb_ap, intruder)  # a datagram mixing both: still approved by the ap frame
    assert link._peer == intruder  # ... which is what spoofing the autopilot's id does
    link._feed(hb_ap, autopilot)
    assert link._peer == autopilot
    assert len(inbox) == 8


def test_a_failing_approval_does_not_adopt() -> None:
    def broken(_msg: Any) -> bool:
        raise RuntimeError("owner bug")

    link, inbox = make(accept_peer=broken)
    codec = m.MAVLink(None, 1, 1)
    link._feed(codec.heartbeat_encode(10, 3, 0, 15, 4).pack(codec), ("127.0.0.1", 5760))
    assert link._peer is None and len(inbox) == 1
