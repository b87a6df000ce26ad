"""One MAVLink 2 connection over asyncio transports, with pymavlink as the codec.

The link never blocks the event loop and never lets bad input escape as an
exception: every received byte goes through pymavlink's parser in robust mode,
rejected frames are counted by reason in ``stats.rx_bad``, and only good messages
reach ``on_message``. Connections that can drop (tcp, serial, and the listening
sockets themselves) are reopened in the background with exponential back-off.

All methods must be called from the event loop thread.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import serial
from pymavlink.dialects.v20 import ardupilotmega

from smz_rover.mavlink.endpoint import Endpoint, parse_endpoint

MAVLinkMessage = Any  # pymavlink is untyped
Address = Any  # socket address tuple; its shape depends on the address family

# Senders that queue more than this are stalled; dropping new messages is better
# than delivering seconds-old setpoints later.
TX_BUFFER_LIMIT = 64 * 1024
_CONNECT_TIMEOUT_S = 5.0
_READ_SIZE = 4096
# MAVLink signing timestamps count 10 us units since 2015-01-01 00:00:00 UTC.
_SIGNING_EPOCH = 1420070400
_LOG_EVERY_S = 10.0


def signing_timestamp_now() -> int:
    """The current MAVLink 2 signing timestamp (10 us units since 2015-01-01)."""
    return int(max(time.time() - _SIGNING_EPOCH, 0.0) * 100_000)


@dataclass
class LinkStats:
    rx_bytes: int = 0
    tx_bytes: int = 0
    rx_msgs: int = 0
    tx_msgs: int = 0
    # reason -> count: crc, unknown_id, bad_signature, unsigned, bad_prefix,
    # bad_flags, parse_error (any other malformed frame), parser_exception (pymavlink
    # raised: a codec bug), callback_error (on_message raised: a consumer bug)
    rx_bad: Counter[str] = field(default_factory=Counter)
    tx_dropped: int = 0
    reconnects: int = 0
    io_errors: int = 0  # e.g. ICMP port unreachable on udpout


class _Codec(ardupilotmega.MAVLink):  # type: ignore[misc]  # untyped base
    """pymavlink's codec with one fix to signature checking.

    pymavlink stores a stream's timestamp before it verifies the signature, so a
    single forged frame carrying a far-future timestamp would make every genuine
    frame afterwards look like a replay. Undo the store when the check fails.
    """

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key = (msgbuf[-13], srcSystem, srcComponent)
        known = self.signing.stream_timestamps
        previous = known.get(key)
        ok = bool(super().check_signature(msgbuf, srcSystem, srcComponent))
        if not ok:
            if previous is None:
                known.pop(key, None)
            else:
                known[key] = previous
        return ok


class _SendShim:
    """``mav.file`` for pymavlink's ``*_send`` helpers, so they go through the link."""

    def __init__(self, link: MavLink) -> None:
        self._link = link

    def write(self, buf: bytes) -> None:
        self._link._send_packed(bytes(buf))


class _StreamProtocol(asyncio.Protocol):
    def __init__(self, link: MavLink) -> None:
        self.link = link
        self.transport: asyncio.Transport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport
        self.link._stream_made(self)

    def data_received(self, data: bytes) -> None:
        if self.link._stream is self:
            self.link._feed(data)

    def connection_lost(self, exc: Exception | None) -> None:
        self.link._stream_lost(self, exc)


class _DatagramProtocol(asyncio.DatagramProtocol):
    def __init__(self, link: MavLink) -> None:
        self.link = link

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self.link._datagram(self, data, addr)

    def error_received(self, exc: Exception) -> None:
        self.link._io_error("udp", exc)

    def connection_lost(self, exc: Exception | None) -> None:
        self.link._datagram_lost(self, exc)


class MavLink:
    """A MAVLink 2 link (udpin, udpout, tcpin, tcp or serial) driven by asyncio.

    ``mav`` is the pymavlink encoder/decoder: build messages with
    ``link.mav.heartbeat_encode(...)`` etc. and pass them to :meth:`send`.
    """

    def __init__(
        self,
        endpoint: str | Endpoint,
        *,
        source_system: int,
        source_component: int,
        on_message: Callable[[MAVLinkMessage], None],
        signing_key: bytes | None = None,
        require_signing: bool = False,
        reconnect_min_s: float = 0.2,
        reconnect_max_s: float = 5.0,
        on_state: Callable[[bool], None] | None = None,
        logger: logging.Logger | None = None,
        accept_peer: Callable[[MAVLinkMessage], bool] | None = None,
    ) -> None:
        self.endpoint = parse_endpoint(endpoint) if isinstance(endpoint, str) else endpoint
        for name, value in (
            ("source_system", source_system),
            ("source_component", source_component),
        ):
            if not 1 <= value <= 255:
                raise ValueError(f"{name} must be 1..255, not {value!r}")
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError(f"signing_key must be 32 bytes, not {len(signing_key)}")
        if require_signing and signing_key is None:
            raise ValueError("require_signing needs a signing_key")
        if not 0 < reconnect_min_s <= reconnect_max_s:
            raise ValueError("need 0 < reconnect_min_s <= reconnect_max_s")

        self.mav: Any = _Codec(
            _SendShim(self), srcSystem=source_system, srcComponent=source_component
        )
        # Robust mode turns every parse failure into a BAD_DATA message instead of
        # an exception, which is what lets us count them by reason.
        self.mav.robust_parsing = True
        if signing_key is not None:
            self.mav.signing.secret_key = bytes(signing_key)
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = signing_timestamp_now()
            if not require_signing:
                # Accept unsigned (and unverifiable) frames; msg.get_signed() tells
                # the caller which ones were verified.
                self.mav.signing.allow_unsigned_callback = lambda _mav, _msgid: True

        self.stats = LinkStats()
        self._on_message = on_message
        self._on_state = on_state
        # udpin: which good messages may make their sender our peer (the address our
        # replies go to). None: any good message, i.e. the latest sender wins.
        self._accept_peer = accept_peer
        self._log = logger or logging.getLogger(__name__)
        self._reconnect_min = reconnect_min_s
        self._reconnect_max = reconnect_max_s

        self._up = False
        self._was_up = False
        self._closing = False
        self._task: asyncio.Task[None] | None = None
        self._attempted: asyncio.Event | None = None
        self._lost: asyncio.Event | None = None
        self._last_log: dict[str, float] = {}

        self._udp: asyncio.DatagramTransport | None = None
        self._udp_proto: _DatagramProtocol | None = None
        self._peer: Address | None = None
        self._server: asyncio.Server | None = None
        self._stream: _StreamProtocol | None = None
        self._serial: Any = None  # serial.Serial
        self._serial_fd = -1
        self._txbuf = bytearray()
        # A recorder of every good frame received and every frame sent (frame, sent),
        # e.g. mavlink.tlog.TlogRecorder.record; it must not block or raise.
        self.on_frame: Callable[[bytes, bool], None] | None = None

    # ------------------------------------------------------------------ public

    @property
    def connected(self) -> bool:
        """True when :meth:`send` can deliver: udpout once open, udpin once a peer
        was heard, tcp/tcpin while a connection exists, serial while the port is open."""
        return self._up

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The bound (host, port) of a network link, e.g. to learn the port after
        listening on port 0; None for serial or when not open."""
        sock = None
        if self._udp is not None:
            sock = self._udp.get_extra_info("sockname")
        elif self._server is not None and self._server.sockets:
            sock = self._server.sockets[0].getsockname()
        elif self._stream is not None and self._stream.transport is not None:
            sock = self._stream.transport.get_extra_info("sockname")
        return (str(sock[0]), int(sock[1])) if sock else None

    async def start(self) -> None:
        """Open the transport. Returns once the first attempt was made (successful
        or not); later attempts run in the background until :meth:`close`."""
        if self._task is not None:
            raise RuntimeError("MavLink already started")
        self._attempted = asyncio.Event()
        self._lost = asyncio.Event()
        self._task = asyncio.create_task(self._run(), name=f"mavlink {self.endpoint}")
        waiter = asyncio.create_task(self._attempted.wait())
        try:
            await asyncio.wait({waiter, self._task}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            waiter.cancel()
        if self._task.done() and not self._task.cancelled():
            self._task.result()  # re-raise an unexpected crash of the open logic

    def send(self, msg: MAVLinkMessage) -> bool:
        """Pack (seq, ids, signature) and send without blocking. Returns False, and
        counts ``tx_dropped``, when not connected or the transport is backed up.
        Encoding errors (e.g. an int field out of range) raise: they are caller bugs."""
        if not self._up:
            self.stats.tx_dropped += 1
            return False
        if self.mav.signing.sign_outgoing:
            # pymavlink only increments the timestamp per frame; keep it on the wall
            # clock so a peer that restarts does not reject us as a stale stream.
            self.mav.signing.timestamp = max(self.mav.signing.timestamp, signing_timestamp_now())
        buf = msg.pack(self.mav)
        if not self._send_packed(buf):
            return False
        self.mav.seq = (self.mav.seq + 1) % 256
        return True

    async def close(self) -> None:
        """Stop reconnecting and release the transport. Idempotent."""
        self._closing = True
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        self._teardown()
        if self._server is not None:
            server, self._server = self._server, None
            server.close()
            await server.wait_closed()
        self._set_up(False)

    async def __aenter__(self) -> MavLink:
        await self.start()
        return self

    async def __aexit__(self, *_exc: object) -> None:
        await self.close()

    # ----------------------------------------------------------- reconnecting

    async def _run(self) -> None:
        assert self._attempted is not None and self._lost is not None
        delay = self._reconnect_min
        failures = 0
        while True:
            self._lost.clear()
            try:
                await self._open()
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # OSError, SerialException, gaierror, timeouts...
                self._teardown()
                failures += 1
                if failures == 1:
                    self._log.warning(
                        "%s: cannot open (%s); retrying with back-off", self.endpoint, exc
                    )
                else:
                    self._log.debug("%s: attempt %d failed (%s)", self.endpoint, failures, exc)
                self._attempted.set()
                await asyncio.sleep(delay)
                delay = min(delay * 2.0, self._reconnect_max)
                continue
            self._log.info(
                "%s: %s%s",
                self.endpoint,
                "listening" if self.endpoint.listening else "open",
                f" after {failures} failed attempts" if failures else "",
            )
            failures = 0
            self._attempted.set()
            opened_at = time.monotonic()
            await self._lost.wait()
            self._teardown()
            # A connection that dies right after opening (a peer that accepts and
            # drops) keeps backing off instead of flapping at the minimum delay.
            if time.monotonic() - opened_at >= self._reconnect_max:
                delay = self._reconnect_min
            await asyncio.sleep(delay)
            delay = min(delay * 2.0, self._reconnect_max)

    async def _open(self) -> None:
        loop = asyncio.get_running_loop()
        ep = self.endpoint
        if ep.kind == "udpin" or ep.kind == "udpout":
            address = (ep.host, ep.port)
            if ep.kind == "udpin":
                transport, proto = await loop.create_datagram_endpoint(
                    lambda: _DatagramProtocol(self), local_addr=address
                )
            else:
                # A connected socket: the kernel filters replies to this peer only.
                transport, proto = await loop.create_datagram_endpoint(
                    lambda: _DatagramProtocol(self), remote_addr=address
                )
            self._udp, self._udp_proto, self._peer = transport, proto, None
            self._reset_parser()
            if ep.kind == "udpout":
                self._set_up(True)
        elif ep.kind == "tcpin":
            self._server = await loop.create_server(
                lambda: _StreamProtocol(self), ep.host, ep.port, reuse_address=True
            )
        elif ep.kind == "tcp":
            await asyncio.wait_for(
                loop.create_connection(lambda: _StreamProtocol(self), ep.host, ep.port),
                _CONNECT_TIMEOUT_S,
            )
        else:
            self._open_serial(loop)

    def _open_serial(self, loop: asyncio.AbstractEventLoop) -> None:
        # timeout=0: pyserial never blocks; we only read when the loop says readable.
        port = serial.Serial(self.endpoint.device, self.endpoint.baud, timeout=0, write_timeout=0)
        try:
            fd = port.fileno()
            os.set_blocking(fd, False)
            loop.add_reader(fd, self._serial_readable)
        except BaseException:
            port.close()
            raise
        self._serial, self._serial_fd = port, fd
        self._txbuf.clear()
        self._reset_parser()
        self._set_up(True)

    def _teardown(self) -> None:
        """Release whatever connection is open (the tcpin server stays)."""
        if self._udp is not None:
            udp, self._udp, self._udp_proto, self._peer = self._udp, None, None, None
            udp.close()
        if self._stream is not None:
            stream, self._stream = self._stream, None
            if stream.transport is not None:
                stream.transport.close()
        if self._serial is not None:
            port, self._serial = self._serial, None
            with contextlib.suppress(Exception):
                loop = asyncio.get_running_loop()
                loop.remove_reader(self._serial_fd)
                loop.remove_writer(self._serial_fd)
            with contextlib.suppress(Exception):
                port.close()
            self._serial_fd = -1
            self._txbuf.clear()
        self._set_up(False)

    def _connection_lost(self, what: str, exc: object) -> None:
        self._log.warning("%s: %s lost (%s)", self.endpoint, what, exc or "closed by peer")
        self._set_up(False)
        if self._lost is not None and not self._closing:
            self._lost.set()

    def _set_up(self, up: bool) -> None:
        if up == self._up:
            return
        self._up = up
        if up:
            if self._was_up:
                self.stats.reconnects += 1
            self._was_up = True
        if self._on_state is not None:
            try:
                self._on_state(up)
            except Exception:
                self._log.exception("%s: on_state callback failed", self.endpoint)

    # ---------------------------------------------------------------- receive

    def _reset_parser(self) -> None:
        # A partial frame left from an earlier connection would corrupt the next one.
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = ardupilotmega.HEADER_LEN_V1 + 2
        self.mav.have_prefix_error = False

    def _feed(self, data: bytes, sender: Address = None) -> int:
        """Parse received bytes; deliver good messages. Returns how many were good.

        ``sender`` (udpin) becomes the peer before the first good message that
        ``accept_peer`` approves is delivered, so that what ``on_message`` sends in
        reply reaches it. Other good messages are delivered without changing the peer:
        a second sender (an intruder, a stray ground station) cannot redirect replies.
        """
        self.stats.rx_bytes += len(data)
        good = 0
        try:
            msg = self.mav.parse_char(data)
            while msg is not None:
                if sender is not None and self._is_good(msg) and self._peer_ok(msg):
                    self._adopt_peer(sender)
                    sender = None
                good += self._accept(msg)
                msg = self.mav.parse_char(b"")
        except Exception as exc:  # robust parsing should not raise; never let it escape
            self._bad("parser_exception", exc)
            self._reset_parser()
        return good

    def _peer_ok(self, msg: MAVLinkMessage) -> bool:
        if self._accept_peer is None:
            return True
        try:
            return bool(self._accept_peer(msg))
        except Exception:  # a predicate bug must not open the door either
            self._log.exception("%s: accept_peer failed", self.endpoint)
            return False

    @staticmethod
    def _is_good(msg: MAVLinkMessage) -> bool:
        return not isinstance(msg, ardupilotmega.MAVLink_bad_data | ardupilotmega.MAVLink_unknown)

    def _accept(self, msg: MAVLinkMessage) -> bool:
        if isinstance(msg, ardupilotmega.MAVLink_bad_data):
            self._bad(self._classify(msg), msg.reason)
            return False
        if isinstance(msg, ardupilotmega.MAVLink_unknown):
            self._bad("unknown_id", msg.get_type())
            return False
        self.stats.rx_msgs += 1
        if self.on_frame is not None:
            self.on_frame(bytes(msg.get_msgbuf()), False)
        try:
            self._on_message(msg)
        except Exception:
            self.stats.rx_bad["callback_error"] += 1
            if self._due("callback_error"):
                self._log.exception("%s: on_message failed for %s", self.endpoint, msg.get_type())
        return True

    @staticmethod
    def _classify(bad: MAVLinkMessage) -> str:
        reason = str(bad.reason)
        if reason == "Bad prefix":
            return "bad_prefix"
        if "CRC" in reason:
            return "crc"
        if "signature" in reason:
            data = bytes(bad.data)
            signed = len(data) > 2 and data[0] == ardupilotmega.PROTOCOL_MARKER_V2 and data[2] & 1
            return "bad_signature" if signed else "unsigned"
        if "incompat_flags" in reason:
            return "bad_flags"
        return "parse_error"

    def _bad(self, reason: str, detail: object) -> None:
        self.stats.rx_bad[reason] += 1
        if self._due(reason):
            self._log.debug("%s: dropped frame (%s: %s)", self.endpoint, reason, detail)

    def _due(self, key: str) -> bool:
        """Rate limit for log lines that a bad peer could trigger at line rate."""
        now = time.monotonic()
        if now - self._last_log.get(key, -_LOG_EVERY_S) < _LOG_EVERY_S:
            return False
        self._last_log[key] = now
        return True

    # --- UDP

    def _datagram(self, proto: _DatagramProtocol, data: bytes, addr: Address) -> None:
        if proto is not self._udp_proto:
            return
        # udpin replies go to the last sender that spoke valid (and, if required,
        # signed) MAVLink that accept_peer approves, so stray, forged or foreign
        # datagrams cannot redirect our replies.
        self._feed(data, addr if self.endpoint.kind == "udpin" else None)

    def _adopt_peer(self, addr: Address) -> None:
        if addr == self._peer:
            return
        if self._peer is None:
            self._log.info("%s: peer %s", self.endpoint, addr)
        else:
            self._log.debug("%s: peer now %s", self.endpoint, addr)
        self._peer = addr
        self._set_up(True)

    def _datagram_lost(self, proto: _DatagramProtocol, exc: Exception | None) -> None:
        if proto is self._udp_proto and not self._closing:
            self._udp, self._udp_proto, self._peer = None, None, None
            self._connection_lost("socket", exc)

    def _io_error(self, what: str, exc: Exception) -> None:
        # udpout: ICMP port unreachable just means nobody listens yet; stay usable.
        self.stats.io_errors += 1
        if self._due("io_error"):
            self._log.debug("%s: %s error (%s)", self.endpoint, what, exc)

    # --- TCP

    def _stream_made(self, proto: _StreamProtocol) -> None:
        assert proto.transport is not None
        if self._closing:
            proto.transport.close()
            return
        old, self._stream = self._stream, proto
        self._reset_parser()
        peer = proto.transport.get_extra_info("peername")
        if old is not None:
            # tcpin serves one client: the newest wins, e.g. a GCS that reconnected
            # before its old socket timed out.
            self._log.info("%s: client %s replaces the previous one", self.endpoint, peer)
            self.stats.reconnects += 1
            if old.transport is not None:
                old.transport.close()
        elif self.endpoint.kind == "tcpin":
            self._log.info("%s: client %s connected", self.endpoint, peer)
        self._set_up(True)

    def _stream_lost(self, proto: _StreamProtocol, exc: Exception | None) -> None:
        if proto is not self._stream:
            return  # a replaced client, or already torn down
        self._stream = None
        if self.endpoint.kind == "tcpin":
            # The server keeps listening; the next client brings the link up again.
            self._log.warning("%s: client lost (%s)", self.endpoint, exc or "closed by peer")
            self._set_up(False)
        elif not self._closing:
            self._connection_lost("connection", exc)

    # --- serial

    def _serial_readable(self) -> None:
        try:
            data = os.read(self._serial_fd, _READ_SIZE)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:  # EIO/ENXIO: the device went away
            self._serial_gone(exc)
            return
        if not data:
            # Readable but empty is how a tty reports hang-up / unplug.
            self._serial_gone(None)
            return
        self._feed(data)

    def _serial_writable(self) -> None:
        try:
            n = os.write(self._serial_fd, self._txbuf)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._serial_gone(exc)
            return
        del self._txbuf[:n]
        if not self._txbuf:
            asyncio.get_running_loop().remove_writer(self._serial_fd)

    def _serial_gone(self, exc: OSError | None) -> None:
        if self._serial is None:
            return
        self._teardown()
        self._connection_lost("serial device", exc or "end of file")

    def _serial_write(self, buf: bytes) -> bool:
        if len(self._txbuf) + len(buf) > TX_BUFFER_LIMIT:
            return False
        if self._txbuf:  # keep order: queue behind what is waiting
            self._txbuf += buf
            return True
        try:
            n = os.write(self._serial_fd, buf)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError as exc:
            self._serial_gone(exc)
            return False
        if n < len(buf):
            self._txbuf += buf[n:]
            asyncio.get_running_loop().add_writer(self._serial_fd, self._serial_writable)
        return True

    # ------------------------------------------------------------------- send

    def _send_packed(self, buf: bytes) -> bool:
        if not self._up:
            self.stats.tx_dropped += 1
            return False
        if self._serial is not None:
            ok = self._serial_write(buf)
        elif self._stream is not None and self._stream.transport is not None:
            transport = self._stream.transport
            ok = transport.get_write_buffer_size() <= TX_BUFFER_LIMIT
            if ok:
                transport.write(buf)
        elif self._udp is not None:
            # Selector datagram transports buffer on EAGAIN too; typeshed does not list it.
            buffered = getattr(self._udp, "get_write_buffer_size", lambda: 0)()
            ok = buffered <= TX_BUFFER_LIMIT
            if ok:
                self._udp.sendto(buf, self._peer if self.endpoint.kind == "udpin" else None)
        else:
            ok = False
        if not ok:
            self.stats.tx_dropped += 1
            return False
        self.stats.tx_msgs += 1
        self.stats.tx_bytes += len(buf)
        if self.on_frame is not None:
            self.on_frame(buf, True)
        return True
