"""MavLink over real loopback sockets and a pty: exchange, reconnect, signing, bad input.

Every wait is on an event with a timeout; nothing sleeps to synchronise. Where a
test must know that a rejected frame was processed, it sends a good marker frame
behind it on the same socket (or in the same datagram) and waits for the marker.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import struct
from collections.abc import Callable, Coroutine, Iterator
from pathlib import Path
from typing import Any, Generic, TypeVar

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as m

from smz_rover.mavlink.link import MavLink, signing_timestamp_now

T = TypeVar("T")
KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
FAST: dict[str, Any] = {"reconnect_min_s": 0.02, "reconnect_max_s": 0.1}


def run(coro: Coroutine[Any, Any, T], timeout: float = 20.0) -> T:
    """asyncio.run with an overall timeout, failing on any error the loop swallowed."""

    async def main() -> T:
        errors: list[dict[str, Any]] = []
        asyncio.get_running_loop().set_exception_handler(lambda _loop, ctx: errors.append(ctx))
        result = await asyncio.wait_for(coro, timeout)
        assert not errors, errors
        return result

    return asyncio.run(main())


class Recorder(Generic[T]):
    """A callback that records its argument and lets a test await a matching one."""

    def __init__(self) -> None:
        self.items: list[T] = []
        self._changed = asyncio.Event()

    def __call__(self, item: T) -> None:
        self.items.append(item)
        self._changed.set()

    async def wait_for(self, pred: Callable[[T], bool], start: int = 0, timeout: float = 5.0) -> T:
        async def scan() -> T:
            seen = start
            while True:
                for item in self.items[seen:]:
                    if pred(item):
                        return item
                seen = max(seen, len(self.items))
                self._changed.clear()
                await self._changed.wait()

        return await asyncio.wait_for(scan(), timeout)


def hb(link: MavLink, custom_mode: int = 0) -> Any:
    return link.mav.heartbeat_encode(18, 8, 0, custom_mode, 4)


def is_hb(mode: int) -> Callable[[Any], bool]:
    return lambda msg: msg.get_type() == "HEARTBEAT" and msg.custom_mode == mode


def make(
    endpoint: str, inbox: Recorder[Any], sysid: int = 1, compid: int = 1, **kw: Any
) -> MavLink:
    return MavLink(endpoint, source_system=sysid, source_component=compid, on_message=inbox, **kw)


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def local_port(link: MavLink) -> int:
    address = link.local_address
    assert address is not None
    return address[1]


# --- UDP --------------------------------------------------------------------------


def test_udpin_udpout_exchange() -> None:
    async def body() -> None:
        server_in, client_in = Recorder[Any](), Recorder[Any]()
        server_states = Recorder[bool]()
        server = make("udpin:127.0.0.1:0", server_in, 1, 1, on_state=server_states)
        await server.start()
        client = make(f"udpout:127.0.0.1:{local_port(server)}", client_in, 255, 191)
        await client.start()
        try:
            assert client.connected  # udpout can send at once
            assert not server.connected  # udpin has nobody to reply to yet
            assert not server.send(hb(server, 1))
            assert server.stats.tx_dropped == 1

            assert client.send(hb(client, 7))
            got = await server_in.wait_for(is_hb(7))
            assert (got.get_srcSystem(), got.get_srcComponent()) == (255, 191)
            assert server.connected and server_states.items == [True]

            assert server.send(hb(server, 8))
            got = await client_in.wait_for(is_hb(8))
            assert (got.get_srcSystem(), got.get_srcComponent()) == (1, 1)

            # pymavlink's *_send helpers go through the link as well.
            client.mav.heartbeat_send(18, 8, 0, 9, 4)
            await server_in.wait_for(is_hb(9))
            assert server.stats.rx_msgs == 2 and client.stats.tx_msgs == 2
            assert server.stats.rx_bytes == client.stats.tx_bytes > 0
            assert not server.stats.rx_bad
        finally:
            await client.close()
            await server.close()
        assert not server.connected and server_states.items == [True, False]

    run(body())


def test_udpin_replies_to_latest_sender() -> None:
    async def body() -> None:
        server_in, a_in, b_in = Recorder[Any](), Recorder[Any](), Recorder[Any]()
        async with make("udpin:127.0.0.1:0", server_in) as server:
            port = local_port(server)
            async with (
                make(f"udpout:127.0.0.1:{port}", a_in, 2) as a,
                make(f"udpout:127.0.0.1:{port}", b_in, 3) as b,
            ):
                a.send(hb(a, 1))
                await server_in.wait_for(is_hb(1))
                b.send(hb(b, 2))
                await server_in.wait_for(is_hb(2))
                server.send(hb(server, 3))
                await b_in.wait_for(is_hb(3))
                assert a_in.items == []

    run(body())


# --- TCP --------------------------------------------------------------------------


def test_tcp_exchange_and_reconnect_after_server_restart() -> None:
    async def body() -> None:
        server_in, client_in = Recorder[Any](), Recorder[Any]()
        server_states, client_states = Recorder[bool](), Recorder[bool]()
        port = free_port(socket.SOCK_STREAM)
        client = make(f"tcp:127.0.0.1:{port}", client_in, 255, 191, on_state=client_states, **FAST)
        # The client comes first: its first attempt fails, it keeps retrying.
        await client.start()
        assert not client.connected
        server = make(f"tcpin:127.0.0.1:{port}", server_in, on_state=server_states)
        await server.start()
        try:
            await client_states.wait_for(lambda up: up)
            await server_states.wait_for(lambda up: up)
            assert client.send(hb(client, 1))
            await server_in.wait_for(is_hb(1))
            assert server.send(hb(server, 2))
            await client_in.wait_for(is_hb(2))

            await server.close()
            await client_states.wait_for(lambda up: not up)
            assert not client.send(hb(client, 3))

            server = make(f"tcpin:127.0.0.1:{port}", server_in)
            await server.start()
            await client_states.wait_for(lambda up: up, start=2)
            assert client_states.items == [True, False, True]
            assert client.stats.reconnects == 1
            assert client.send(hb(client, 4))
            await server_in.wait_for(is_hb(4))
            assert server.send(hb(server, 5))
            await client_in.wait_for(is_hb(5))
        finally:
            await client.close()
            await server.close()

    run(body())


def test_tcpin_newest_client_replaces_old_and_loss_is_reported() -> None:
    async def body() -> None:
        server_in, a_in, b_in = Recorder[Any](), Recorder[Any](), Recorder[Any]()
        server_states, a_states = Recorder[bool](), Recorder[bool]()
        async with make("tcpin:127.0.0.1:0", server_in, on_state=server_states) as server:
            port = local_port(server)
            # A slow reconnect keeps the replaced client from grabbing the server back.
            a = make(
                f"tcp:127.0.0.1:{port}",
                a_in,
                2,
                on_state=a_states,
                reconnect_min_s=30,
                reconnect_max_s=30,
            )
            await a.start()
            a.send(hb(a, 1))
            await server_in.wait_for(is_hb(1))

            async with make(f"tcp:127.0.0.1:{port}", b_in, 3, **FAST) as b:
                b.send(hb(b, 2))
                await server_in.wait_for(is_hb(2))
                await a_states.wait_for(lambda up: not up)  # server dropped the old client
                await a.close()
                server.send(hb(server, 3))
                await b_in.wait_for(is_hb(3))
                assert a_in.items == []
                assert server.stats.reconnects == 1
            # The only client left: the server is down until someone connects again.
            await server_states.wait_for(lambda up: not up)
            assert not server.connected
            assert not server.send(hb(server, 4))

    run(body())


def test_tcp_stream_split_into_single_bytes() -> None:
    async def body() -> None:
        inbox = Recorder[Any]()
        async with make("tcpin:127.0.0.1:0", inbox) as server:
            _, writer = await asyncio.open_connection("127.0.0.1", local_port(server))
            codec = m.MAVLink(None, 9, 9)
            frames = b"".join(codec.heartbeat_encode(18, 8, 0, n, 4).pack(codec) for n in (1, 2))
            for byte in frames:
                writer.write(bytes([byte]))
                await writer.drain()
            await inbox.wait_for(is_hb(2))
            assert [msg.custom_mode for msg in inbox.items] == [1, 2]
            writer.close()
            await writer.wait_closed()

    run(body())


# --- serial (pty) -----------------------------------------------------------------


class PtyPeer:
    """The far end of a pty: a plain pymavlink codec on the master fd."""

    def __init__(self) -> None:
        self.master, self._slave = os.openpty()
        # Keep a slave fd open: with none open the master reports EIO in a busy loop.
        self.path = os.ttyname(self._slave)
        os.set_blocking(self.master, False)
        self.codec = m.MAVLink(None, 1, 1)
        self.codec.robust_parsing = True
        self.inbox = Recorder[Any]()
        asyncio.get_running_loop().add_reader(self.master, self._readable)

    def _readable(self) -> None:
        try:
            data = os.read(self.master, 4096)
        except BlockingIOError:
            return
        for msg in self.codec.parse_buffer(data) or []:
            self.inbox(msg)

    def send_hb(self, mode: int) -> None:
        os.write(self.master, self.codec.heartbeat_encode(10, 3, 0, mode, 4).pack(self.codec))

    def close(self) -> None:
        asyncio.get_running_loop().remove_reader(self.master)
        os.close(self.master)
        os.close(self._slave)


def test_serial_pty_exchange() -> None:
    async def body() -> None:
        peer = PtyPeer()
        inbox = Recorder[Any]()
        try:
            async with make(f"serial:{peer.path}:57600", inbox, 255, 191) as link:
                assert link.connected
                peer.send_hb(10)
                got = await inbox.wait_for(is_hb(10))
                assert got.get_srcSystem() == 1
                assert link.send(hb(link, 11))
                got = await peer.inbox.wait_for(is_hb(11))
                assert got.get_srcComponent() == 191
        finally:
            peer.close()

    run(body())


def test_serial_device_vanishes_and_reappears(tmp_path: Path) -> None:
    def point(link_path: Path, target: str) -> None:
        tmp = link_path.with_suffix(".new")
        tmp.symlink_to(target)
        tmp.replace(link_path)  # atomic, like udev re-creating /dev/serial/by-id/...

    async def body() -> None:
        device = tmp_path / "ttyAutopilot"
        first = PtyPeer()
        point(device, first.path)
        inbox, states = Recorder[Any](), Recorder[bool]()
        async with make(f"serial:{device}:115200", inbox, on_state=states, **FAST) as link:
            first.send_hb(1)
            await inbox.wait_for(is_hb(1))

            first.close()  # hang-up: the link reads EOF/EIO
            await states.wait_for(lambda up: not up)
            assert not link.send(hb(link, 2))

            second = PtyPeer()
            try:
                point(device, second.path)
                await states.wait_for(lambda up: up, start=2)
                assert link.stats.reconnects == 1
                second.send_hb(3)
                await inbox.wait_for(is_hb(3))
                assert link.send(hb(link, 4))
                await second.inbox.wait_for(is_hb(4))
            finally:
                second.close()

    run(body())


def test_serial_backpressure_queues_then_drops_then_drains() -> None:
    async def body() -> None:
        peer = PtyPeer()
        loop = asyncio.get_running_loop()
        loop.remove_reader(peer.master)  # a stalled receiver: the pty fills up
        try:
            async with make(f"serial:{peer.path}:115200", Recorder[Any]()) as link:
                accepted = 0
                for n in range(20_000):
                    if not link.send(link.mav.statustext_encode(6, f"{n:050d}".encode())):
                        break
                    accepted = n + 1
                assert 0 < accepted < 20_000
                assert link.stats.tx_dropped == 1
                loop.add_reader(peer.master, peer._readable)
                last = f"{accepted - 1:050d}"
                await peer.inbox.wait_for(lambda msg: getattr(msg, "text", None) == last)
                texts = [msg.text for msg in peer.inbox.items]
                assert texts == [f"{n:050d}" for n in range(accepted)]  # in order, none lost
        finally:
            peer.close()

    run(body())


# --- signing ----------------------------------------------------------------------


@contextlib.contextmanager
def sending_as(link: MavLink, *, signed: bool = True, key: bytes | None = None) -> Iterator[None]:
    """Temporarily change how ``link`` signs, to produce unsigned or forged frames
    from the same socket as the good marker frame that follows them."""
    signing = link.mav.signing
    saved = (signing.sign_outgoing, signing.secret_key)
    signing.sign_outgoing, signing.secret_key = signed, key or saved[1]
    try:
        yield
    finally:
        signing.sign_outgoing, signing.secret_key = saved


def test_signing_both_ways_and_rejections() -> None:
    async def body() -> None:
        server_in, client_in = Recorder[Any](), Recorder[Any]()
        strict: dict[str, Any] = {"signing_key": KEY, "require_signing": True}
        async with make("udpin:127.0.0.1:0", server_in, **strict) as server:
            port = local_port(server)
            async with make(f"udpout:127.0.0.1:{port}", client_in, 255, 191, **strict) as client:
                client.send(hb(client, 1))
                assert (await server_in.wait_for(is_hb(1))).get_signed()
                server.send(hb(server, 2))
                assert (await client_in.wait_for(is_hb(2))).get_signed()

                with sending_as(client, signed=False):
                    client.send(hb(client, 3))
                with sending_as(client, key=OTHER_KEY):
                    client.send(hb(client, 4))
                client.send(hb(client, 5))
                await server_in.wait_for(is_hb(5))
                assert [msg.custom_mode for msg in server_in.items] == [1, 5]
                assert server.stats.rx_bad == {"unsigned": 1, "bad_signature": 1}

    run(body())


def test_unsigned_peer_is_rejected_but_accepted_when_not_required() -> None:
    async def body() -> None:
        strict_in, lax_in, plain_in = Recorder[Any](), Recorder[Any](), Recorder[Any]()
        async with (
            make("udpin:127.0.0.1:0", strict_in, signing_key=KEY, require_signing=True) as strict,
            make("udpin:127.0.0.1:0", lax_in, signing_key=KEY) as lax,
        ):
            for target, inbox in ((strict, strict_in), (lax, lax_in)):
                port = local_port(target)
                async with make(f"udpout:127.0.0.1:{port}", plain_in, 9) as plain:
                    plain.send(hb(plain, 1))
                    # MAVLink 1 frames can never carry a signature.
                    plain.mav.send(hb(plain, 2), force_mavlink1=True)
                    if inbox is lax_in:
                        assert not (await lax_in.wait_for(is_hb(1))).get_signed()
                        await lax_in.wait_for(is_hb(2))
            # The strict side drops both; prove they were processed by a signed marker.
            async with make(
                f"udpout:127.0.0.1:{local_port(strict)}", plain_in, 9, signing_key=KEY
            ) as signed:
                signed.send(hb(signed, 3))
                await strict_in.wait_for(is_hb(3))
            assert [msg.custom_mode for msg in strict_in.items] == [3]
            assert strict.stats.rx_bad == {"unsigned": 2}
            assert not lax.stats.rx_bad

    run(body())


def test_forged_future_timestamp_does_not_lock_out_the_genuine_sender() -> None:
    async def body() -> None:
        server_in, client_in = Recorder[Any](), Recorder[Any]()
        strict: dict[str, Any] = {"signing_key": KEY, "require_signing": True}
        async with make("udpin:127.0.0.1:0", server_in, **strict) as server:
            port = local_port(server)
            async with make(f"udpout:127.0.0.1:{port}", client_in, **strict) as client:
                one_day = 24 * 3600 * 100_000
                with sending_as(client, key=OTHER_KEY):
                    client.mav.signing.timestamp = signing_timestamp_now() + one_day
                    client.send(hb(client, 1))
                client.mav.signing.timestamp = signing_timestamp_now()
                client.send(hb(client, 2))
                await server_in.wait_for(is_hb(2))
                assert server.stats.rx_bad == {"bad_signature": 1}

    run(body())


def test_signing_arguments_are_checked() -> None:
    inbox = Recorder[Any]()
    with pytest.raises(ValueError, match="32 bytes"):
        make("udpin:127.0.0.1:0", inbox, signing_key=b"short")
    with pytest.raises(ValueError, match="require_signing"):
        make("udpin:127.0.0.1:0", inbox, require_signing=True)
    with pytest.raises(ValueError, match="source_system"):
        make("udpin:127.0.0.1:0", inbox, sysid=0)


# --- bad input --------------------------------------------------------------------


def raw_v2(msgid: int, payload: bytes, incompat: int = 0) -> bytes:
    header = struct.pack(
        "<BBBBBBBHB", 0xFD, len(payload), incompat, 0, 0, 7, 7, msgid & 0xFFFF, msgid >> 16
    )
    return header + payload + b"\x00\x00"


def test_garbage_and_corrupt_frames_are_counted_not_raised() -> None:
    async def body() -> None:
        inbox = Recorder[Any]()
        async with make("udpin:127.0.0.1:0", inbox) as server:
            codec = m.MAVLink(None, 7, 7)
            corrupt = bytearray(codec.heartbeat_encode(18, 8, 0, 1, 4).pack(codec))
            corrupt[12] ^= 0x55  # a payload byte: the CRC no longer matches
            marker = codec.heartbeat_encode(18, 8, 0, 2, 4).pack(codec)
            datagram = (
                b"this is not mavlink"
                + bytes(corrupt)
                + raw_v2(0xABCDE, b"\x01\x02\x03")  # an id no dialect knows
                + raw_v2(0, b"\x00" * 9, incompat=0x80)  # a flag we do not implement
                + marker
            )
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.sendto(b"\x00\x01 only garbage", ("127.0.0.1", local_port(server)))
                s.sendto(datagram, ("127.0.0.1", local_port(server)))
                await inbox.wait_for(is_hb(2))
            assert [msg.custom_mode for msg in inbox.items] == [2]
            assert server.stats.rx_bad == {
                "bad_prefix": 2,
                "crc": 1,
                "unknown_id": 1,
                "bad_flags": 1,
            }
            assert server.stats.rx_msgs == 1

    run(body())


def test_callback_errors_are_counted_and_do_not_stop_the_link() -> None:
    received: list[int] = []

    def fragile(msg: Any) -> None:
        received.append(msg.custom_mode)
        if msg.custom_mode == 1:
            raise RuntimeError("consumer bug")

    link = MavLink("udpin:127.0.0.1:0", source_system=1, source_component=1, on_message=fragile)
    codec = m.MAVLink(None, 7, 7)
    data = b"".join(codec.heartbeat_encode(18, 8, 0, n, 4).pack(codec) for n in (1, 2))
    assert link._feed(data) == 2
    assert received == [1, 2]
    assert link.stats.rx_bad == {"callback_error": 1}


@settings(max_examples=300, deadline=None)
@given(chunks=st.lists(st.binary(max_size=300), max_size=8))
def test_random_bytes_never_raise(chunks: list[bytes]) -> None:
    link = MavLink("udpin:127.0.0.1:0", source_system=1, source_component=1, on_message=Recorder())
    codec = m.MAVLink(None, 7, 7)
    good = codec.heartbeat_encode(18, 8, 0, 3, 4).pack(codec)
    for chunk in chunks:
        link._feed(chunk)
    assert link.stats.rx_bytes == sum(map(len, chunks))
    # Whatever state the garbage left, a run of good frames gets through again.
    link._feed(good * 300)
    assert link.stats.rx_msgs > 0
