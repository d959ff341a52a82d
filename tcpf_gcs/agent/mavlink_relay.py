"""Agent side of the MAVLink bridge: a vehicle's raw MAVLink over Zenoh, on demand.

A :class:`MavlinkRelay` sits beside one vehicle's :class:`~tcpf_gcs.agent.mavlink_link.MavlinkLink`
in the agent process:

* **uplink** — every :class:`~tcpf_core.transport.wire.MavlinkFrame` a ground station publishes on
  ``tcpf/<fleet>/<id>/mavlink/up`` is handed to :meth:`MavlinkLink.inject` unchanged (the
  vehicle answers to the agent's socket, and the answer comes back down);
* **downlink** — every frame the link accepts from the vehicle (:meth:`MavlinkLink.on_frame`)
  is published, unchanged, as ``MavlinkFrame(direction=DOWN)`` on ``.../mavlink/down``.

Cost. The offboard link carries some 400 frames/s per vehicle, so the relay

* forwards the downlink only **on demand**: while an uplink frame arrived within
  ``demand_timeout_s`` (the bridge sends its own HEARTBEAT to every vehicle once a second, so a
  running bridge keeps its vehicles relaying even before a ground station speaks); with no
  bridge, the relay costs one cheap callback per frame and publishes nothing;
* **batches** the downlink: frames are collected during the link's poll and published once per
  ``flush_period_s`` (default 20 ms), in messages of at most
  :data:`~tcpf_core.transport.wire.MAX_MAVLINK_BYTES`, always on whole-frame boundaries.

The batching needs a call after each :meth:`~tcpf_gcs.agent.link.VehicleLink.poll`: the agent
process wraps its link in :class:`RelayedLink` (:meth:`MavlinkRelay.wrap`), which is the link
itself plus that call, so neither the agent nor its loop knows about the relay.

Threads: the uplink handler runs on a Zenoh thread and only calls the thread-safe
:meth:`MavlinkLink.inject`; everything else runs in the agent's loop.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from tcpf_core.transport.wire import MAX_MAVLINK_BYTES, Direction, MavlinkFrame

__all__ = ["MavlinkRelay", "RelayCounters", "RelayedLink", "relay_receive_patterns"]

_log = logging.getLogger(__name__)


def relay_receive_patterns(vehicle_ids: list[int]) -> tuple[str, ...]:
    """Zenoh key patterns (relative to ``tcpf/<fleet>/``) the relays of ``vehicle_ids`` need."""
    return tuple(f"{v}/mavlink/up" for v in sorted(vehicle_ids))


@dataclass(frozen=True)
class RelayCounters:
    """What one relay forwarded (cumulative)."""

    up_messages: int = 0
    """Uplink MavlinkFrame messages injected into the link."""
    up_bytes: int = 0
    down_frames: int = 0
    """Vehicle frames published on the downlink."""
    down_messages: int = 0
    """Downlink MavlinkFrame messages published (batches)."""
    down_bytes: int = 0
    down_skipped: int = 0
    """Vehicle frames not forwarded because no ground station wanted them (no demand)."""
    publish_errors: int = 0
    oversized: int = 0
    """Vehicle frames longer than a MavlinkFrame can carry (never for valid MAVLink)."""
    active: bool = False
    """Whether the downlink is being forwarded now."""


class MavlinkRelay:
    """Relay one vehicle's MAVLink between its link and the fleet's Zenoh session.

    Parameters
    ----------
    transport
        The agent process's FleetSession (``on``, ``publish``).
    link
        The vehicle's link: ``on_frame(callback)``, ``inject(bytes)`` and ``vehicle_id``.
    clock
        Monotonic clock, s (the agent's ``clock.monotonic``).
    demand_timeout_s
        The downlink is forwarded while an uplink frame arrived within this time.
    flush_period_s
        Downlink frames are published at most this often (batched in between).
    """

    def __init__(
        self,
        transport: Any,
        link: Any,
        *,
        clock: Callable[[], float],
        demand_timeout_s: float = 5.0,
        flush_period_s: float = 0.02,
    ) -> None:
        if not (math.isfinite(demand_timeout_s) and demand_timeout_s > 0.0):
            raise ValueError(f"demand_timeout_s must be > 0, got {demand_timeout_s!r}")
        if not (math.isfinite(flush_period_s) and flush_period_s >= 0.0):
            raise ValueError(f"flush_period_s must be >= 0, got {flush_period_s!r}")
        self.vehicle_id: int = link.vehicle_id
        self._transport = transport
        self._link = link
        self._clock = clock
        self.demand_timeout_s = demand_timeout_s
        self.flush_period_s = flush_period_s
        self._last_uplink_s = -math.inf
        self._active = False
        self._batch: list[bytes] = []
        self._batch_bytes = 0
        self._next_flush_s = -math.inf
        self._c = dict.fromkeys(
            (
                "up_messages",
                "up_bytes",
                "down_frames",
                "down_messages",
                "down_bytes",
                "down_skipped",
                "publish_errors",
                "oversized",
            ),
            0,
        )
        self._remove = link.on_frame(self._on_frame)
        transport.on(MavlinkFrame, self._on_uplink)

    # ------------------------------------------------------------------ uplink (Zenoh thread)

    def _on_uplink(self, received: Any) -> None:
        body = received.body
        if body.direction is not Direction.UP or body.vehicle_id != self.vehicle_id:
            return
        self._last_uplink_s = self._clock()
        self._link.inject(body.data)
        self._c["up_messages"] += 1
        self._c["up_bytes"] += len(body.data)

    # ------------------------------------------------------------------ downlink (agent loop)

    def _on_frame(self, frame: bytes) -> None:
        if not self._active:
            self._c["down_skipped"] += 1
            return
        if len(frame) > MAX_MAVLINK_BYTES:
            self._c["oversized"] += 1
            return
        if self._batch_bytes + len(frame) > MAX_MAVLINK_BYTES:
            self._publish()
        self._batch.append(frame)
        self._batch_bytes += len(frame)

    def _publish(self) -> None:
        if not self._batch:
            return
        data = b"".join(self._batch)
        n = len(self._batch)
        self._batch.clear()
        self._batch_bytes = 0
        try:
            self._transport.publish(
                self.vehicle_id, MavlinkFrame(self.vehicle_id, Direction.DOWN, data)
            )
        except Exception as exc:  # a closing session, a full queue: never stop the agent
            self._c["publish_errors"] += 1
            _log.debug("vehicle %d: cannot publish MAVLink downlink: %s", self.vehicle_id, exc)
            return
        self._c["down_frames"] += n
        self._c["down_messages"] += 1
        self._c["down_bytes"] += len(data)

    def after_poll(self, now_s: float) -> None:
        """Update the demand and publish the batch if due (call after each link poll)."""
        active = now_s - self._last_uplink_s <= self.demand_timeout_s
        if active != self._active:
            self._active = active
            _log.info(
                "vehicle %d: MAVLink relay %s",
                self.vehicle_id,
                "forwarding (a ground station is bridged)" if active else "idle (no bridge)",
            )
            if not active:
                self._batch.clear()
                self._batch_bytes = 0
        if self._batch and now_s >= self._next_flush_s:
            self._publish()
            self._next_flush_s = now_s + self.flush_period_s

    # ------------------------------------------------------------------ public

    @property
    def counters(self) -> RelayCounters:
        """A snapshot of the counters."""
        return RelayCounters(**self._c, active=self._active)

    def wrap(self) -> RelayedLink:
        """The link with :meth:`after_poll` called after every poll (give it to the agent)."""
        return RelayedLink(self._link, self)

    def close(self) -> None:
        """Stop relaying (the uplink handler is removed, the downlink callback too)."""
        self._transport.off(MavlinkFrame, self._on_uplink)
        self._remove()
        self._batch.clear()


class RelayedLink:
    """A vehicle link whose :meth:`poll` also services its :class:`MavlinkRelay`.

    Everything else (state, setpoints, commands, attributes) is the wrapped link's.
    """

    def __init__(self, link: Any, relay: MavlinkRelay) -> None:
        self._link = link
        self.relay = relay

    def poll(self, now_s: float) -> None:
        """Poll the link, then forward what the relay collected."""
        self._link.poll(now_s)
        self.relay.after_poll(now_s)

    def close(self) -> None:
        """Close the relay, then the link."""
        self.relay.close()
        self._link.close()

    @property
    def inner(self) -> Any:
        """The wrapped link."""
        return self._link

    def __getattr__(self, name: str) -> Any:
        return getattr(self._link, name)
