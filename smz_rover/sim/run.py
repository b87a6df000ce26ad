"""The simulator on a real MAVLink link: ``run_sim`` wires an Autopilot to a MavLink.

Everything the simulated vehicle sends leaves through one link (one socket, tty or
TCP connection), as from a real flight controller whose lidar bridge is routed
through it: autopilot messages are packed by the link's own codec, the lidar
component's by a second pymavlink encoder (own component id and sequence numbers)
writing into the same link. With a signing key, both components' frames are signed.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable, Iterable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from smz_rover.config import ConfigError
from smz_rover.mavlink.endpoint import Endpoint, parse_endpoint
from smz_rover.mavlink.link import MavLink, signing_timestamp_now
from smz_rover.sim.autopilot import EKF_ORIGIN_DELAY_S, PHYSICS_DT_S, Autopilot, Outgoing
from smz_rover.sim.clock import lockstep_physics_dt, run_lockstep, run_realtime
from smz_rover.sim.faults import Fault, FaultSchedule
from smz_rover.world.model import Scenario

# The service listens on udpin:127.0.0.1:14550 by default (MAVProxy's usual output),
# so the simulator sends there, as SITL+MAVProxy would.
DEFAULT_ENDPOINT = "udpout:127.0.0.1:14550"

log = logging.getLogger(__name__)


class SimError(ConfigError):
    """The simulator cannot run (e.g. its endpoint cannot be opened); one line."""


class _Collect:
    """A ``file`` for pymavlink encoders that keeps the packed bytes."""

    def __init__(self) -> None:
        self.buf = bytearray()

    def write(self, data: bytes) -> None:
        self.buf += data


class LinkSender:
    """Sends (component, message) pairs over one MavLink, each from its own component.

    The messages of one call are packed back to back and written together, in
    datagrams of at most ``DATAGRAM_BYTES`` (ArduPilot's UDP/serial drivers also
    write what is queued in chunks, and every MAVLink parser takes several frames
    per datagram). That keeps the per-datagram cost of both ends off the hot path;
    the link's ``stats.tx_msgs`` then counts writes, not messages.
    """

    DATAGRAM_BYTES = 1400  # stays under a 1500-byte MTU

    def __init__(self, link: MavLink) -> None:
        self.link = link
        self._own = int(link.mav.srcComponent)
        self._collect = _Collect()
        self._encoders: dict[int, Any] = {}

    def _encoder(self, component: int) -> Any:
        enc = self._encoders.get(component)
        if enc is None:
            enc = mavlink.MAVLink(self._collect, self.link.mav.srcSystem, component)
            # The link's signing state (key, one timestamp for all): with signing on,
            # the lidar's frames are signed too, as a signing bridge's would be.
            enc.signing = self.link.mav.signing
            self._encoders[component] = enc
        return enc

    def __call__(self, items: list[Outgoing]) -> None:
        if not items:
            return
        link = self.link
        if not link.connected:
            link.stats.tx_dropped += len(items)
            return
        own = link.mav
        shim = own.file  # the link's writer: everything still goes through the link
        if own.signing.sign_outgoing:
            own.signing.timestamp = max(own.signing.timestamp, signing_timestamp_now())
        out = self._collect.buf
        own.file = self._collect
        try:
            for component, msg in items:
                before = len(out)
                # pymavlink's send packs (ids, seq, signature), writes, bumps seq.
                (own if component == self._own else self._encoder(component)).send(msg)
                if len(out) > self.DATAGRAM_BYTES and before:
                    shim.write(bytes(out[:before]))  # whole frames only
                    del out[:before]
        finally:
            own.file = shim
        if out:
            shim.write(bytes(out))
            out.clear()


async def run_sim(
    scenario: Scenario,
    endpoint: str | Endpoint = DEFAULT_ENDPOINT,
    *,
    speedup: float = 1.0,
    seed: int | None = None,
    lockstep_period_s: float | None = None,
    lockstep_grace_s: float = 2.0,
    lockstep_startup_s: float = 30.0,
    duration_s: float | None = None,
    system_id: int = 1,
    component_id: int = 1,
    tx_delay_s: float = 0.0,
    truth_csv: str | None = None,
    faults: Iterable[Fault] = (),
    stop: asyncio.Event | None = None,
    on_ready: Callable[[Autopilot, MavLink], None] | None = None,
    lockstep_barrier: Callable[[float], Awaitable[None]] | None = None,
    signing_key: bytes | None = None,
    require_signing: bool = False,
    ekf_origin_delay_s: float = EKF_ORIGIN_DELAY_S,
    lidar_endpoint: str | Endpoint | None = None,
    params: dict[str, float] | None = None,
) -> Autopilot:
    """Simulate ``scenario`` behind ``endpoint`` until ``stop`` is set or ``duration_s``
    of simulated time has passed (forever if neither); returns the Autopilot, whose
    ``truth`` holds the ground-truth log and ``collision`` the first collision.

    ``lockstep_period_s`` switches to lockstep with a controller of that tick period
    (``speedup`` is then ignored). ``seed`` overrides the scenario's seed (sensor
    noise and dropouts). ``tx_delay_s`` delays every outgoing message by that much
    simulated time. ``faults`` is a fault-injection schedule (``smz_rover.sim.faults``;
    ``ap.faults.log`` then says when each started and ended). ``on_ready`` is called
    once the link is open, before time starts
    (tests use it to learn the bound port and to reach the Autopilot).
    ``lockstep_barrier`` is awaited after every lockstep tick (``run_lockstep``'s
    ``barrier``): the fleet runner's shared clock. ``signing_key`` (32 bytes) signs
    everything the vehicle sends; ``require_signing`` drops unsigned or badly signed
    frames it receives (MavLink's arguments of the same names). ``ekf_origin_delay_s``:
    how long after boot the EKF has an origin (no local position, no GUIDED before).
    ``lidar_endpoint``: the lidar bridge talks on its own link there (wiring (c) of
    docs/service.md) instead of through the autopilot's. ``params`` overrides
    parameters (ArduPilot names) after the scenario's autopilot block.

    Raises SimError (one line) when the endpoint is malformed or cannot be opened.
    """
    try:
        ep = parse_endpoint(endpoint) if isinstance(endpoint, str) else endpoint
        lidar_ep = (
            parse_endpoint(lidar_endpoint) if isinstance(lidar_endpoint, str) else lidar_endpoint
        )
    except ValueError as exc:
        raise SimError(str(exc)) from None
    if lockstep_period_s is not None and not lockstep_period_s > 0.0:
        raise SimError(f"lockstep period must be > 0 s, not {lockstep_period_s}")
    if not speedup > 0.0:
        raise SimError(f"speedup must be > 0, not {speedup}")
    dt = PHYSICS_DT_S if lockstep_period_s is None else lockstep_physics_dt(lockstep_period_s)
    ap = Autopilot(
        scenario,
        system_id=system_id,
        component_id=component_id,
        seed=seed,
        physics_dt=dt,
        tx_delay_s=tx_delay_s,
        ekf_origin_delay_s=ekf_origin_delay_s,
        lidar_routed=lidar_ep is None,
        params=params,
    )
    schedule = list(faults)
    if schedule:
        ap.faults = FaultSchedule(schedule)
    stop = stop or asyncio.Event()
    link = MavLink(
        ep,
        source_system=system_id,
        source_component=component_id,
        on_message=ap.handle,
        signing_key=signing_key,  # MAVLink 2 signing, as the service's (mavlink/signing.py)
        require_signing=require_signing,
    )
    await link.start()
    lidar_link: MavLink | None = None
    if lidar_ep is not None:
        # The bridge's own link: it only sends (OBSTACLE_DISTANCE, its HEARTBEAT).
        lidar_link = MavLink(
            lidar_ep,
            source_system=system_id,
            source_component=scenario.sensors.lidar.component_id,
            on_message=lambda msg: None,
            signing_key=signing_key,
        )
        await lidar_link.start()
    try:
        if ep.kind != "tcp" and not link.connected and link.local_address is None:
            # Listening sockets and serial ports open at once or not at all (a tcp
            # client, by contrast, may just be early and keeps retrying).
            what = ep.device if ep.kind == "serial" else f"{ep.host}:{ep.port}"
            raise SimError(f"cannot open MAVLink endpoint {ep} ({what})")
        if on_ready is not None:
            on_ready(ap, link)
        send = LinkSender(link)
        if lidar_link is not None:
            bridge = LinkSender(lidar_link)
            to_autopilot_link = send

            def send_both(items: list[Outgoing]) -> None:
                to_autopilot_link(items)
                bridge(ap.emitter.drain_lidar())

            send = send_both  # type: ignore[assignment]
        if lockstep_period_s is None:
            await run_realtime(ap, send, speedup=speedup, stop=stop, duration_s=duration_s)
        else:
            await run_lockstep(
                ap,
                send,
                period_s=lockstep_period_s,
                stop=stop,
                duration_s=duration_s,
                grace_s=lockstep_grace_s,
                startup_timeout_s=lockstep_startup_s,
                barrier=lockstep_barrier,
            )
    finally:
        await link.close()
        if lidar_link is not None:
            await lidar_link.close()
        if truth_csv is not None:
            ap.write_csv(truth_csv)
    return ap
