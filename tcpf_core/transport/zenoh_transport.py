"""Zenoh transport of tcpf: the one module of the project that imports :mod:`zenoh`.

A :class:`FleetSession` is a process's single Zenoh session for one fleet. It

* publishes :mod:`tcpf_core.transport.wire` messages on ``tcpf/<fleet>/<vehicle>/<topic>`` (declared
  publishers are cached; each sender stream gets its own sequence numbers);
* receives through ONE wildcard subscriber (``tcpf/<fleet>/**`` by default; measured: the
  Python callback per sample dominates CPU, so one subscriber per process, not one per key),
  decodes and validates every sample (fleet tag, version, sender id against the key, replays)
  and hands accepted ones to handlers registered per message type; every drop is counted by
  reason (:class:`TransportCounters`);
* declares liveliness tokens ``tcpf/<fleet>/<id>/alive`` and tracks who is alive;
* serves commands as queryables ``tcpf/<fleet>/<id>/cmd`` and sends them (:meth:`command`).

Threads: Zenoh calls every callback (sample handlers, command handlers, join/leave callbacks)
from its own threads: one Python thread per subscriber, queryable and liveliness subscriber,
never the thread that created the session. Keep callbacks short (hand the message to your own
loop through a queue); a slow sample handler delays every later sample of that subscriber.

Configuration (:class:`ZenohSettings`): the embedded default is one *router* session, hosted by
the process that owns the fleet's rendezvous point, listening on ``tcp/127.0.0.1:<port>``, and
every other process a *client* of it (measured: 20 clients through one router use ~1.6 cores,
20 full-mesh peers saturate both). Multicast scouting is always off and nothing listens beyond
the loopback interface unless a user's JSON5 file says so. The user's JSON5 file (routers on
other hosts, TLS, user/password authentication) wins over every default. See
``docs/protocol.md``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import Future
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Generic, Literal, TypeVar

import zenoh

from tcpf_core.config import ConfigError
from tcpf_core.transport.wire import (
    Body,
    Command,
    Coord,
    Direction,
    DropReason,
    Envelope,
    Event,
    Header,
    Latch,
    MavlinkFrame,
    MsgType,
    Pace,
    ReplayGuard,
    Reply,
    ReplyStatus,
    Telemetry,
    UnknownTypeError,
    UnsupportedVersionError,
    WireError,
    alive_key,
    check_fleet_name,
    command_key,
    data_key,
    decode,
    encode,
    fleet_prefix,
    fleet_tag,
    is_ground_station_id,
    is_vehicle_id,
    parse_alive_key,
    parse_data_key,
    route_problem,
)

__all__ = [
    "CommandHandler",
    "FleetSession",
    "Received",
    "TransportCounters",
    "TransportError",
    "ZenohRouter",
    "ZenohSettings",
    "default_ground_station_id",
]

_log = logging.getLogger(__name__)

BodyT = TypeVar("BodyT", bound=Body)
Mode = Literal["peer", "client", "router"]
_MODES = ("peer", "client", "router")
_LOOPBACK = "127.0.0.1"
_U32 = 0xFFFF_FFFF


class TransportError(RuntimeError):
    """A Zenoh session could not be opened or used (the message names the endpoints)."""


# --------------------------------------------------------------------------------------------
# Settings


@dataclass(frozen=True)
class ZenohSettings:
    """How a process's Zenoh session is configured.

    Build with the class methods: :meth:`embedded` (the default topology),
    :meth:`loopback_router`, :meth:`loopback_client`, :meth:`loopback_peer`, :meth:`from_file`.

    Parameters
    ----------
    mode
        Zenoh mode: ``"router"`` (the rendezvous point others connect to), ``"client"`` (one
        connection to a router; the cheapest for many processes) or ``"peer"`` (connects to
        every other peer it learns of: a full mesh).
    listen
        Zenoh locators to listen on (``tcp/127.0.0.1:7447``); empty: listen nowhere.
    connect
        Zenoh locators to connect to.
    config_file
        A user's Zenoh JSON5 file. Every key it sets wins over the fields above (see
        :meth:`zenoh_config`).
    user, password
        Credentials for Zenoh's user/password authentication (``transport/auth/usrpwd``),
        given together. A router that requires authentication also needs ``credentials_file``.
    credentials_file
        File of accepted ``user:password`` lines, one per line (``usrpwd/dictionary_file``):
        set on the session that others connect to (the router).
    connect_timeout_s
        How long opening the session keeps retrying ``connect`` (s); None: Zenoh's default
        (a client fails at once when its router is not up; routers and peers retry forever
        in the background).
    """

    mode: Mode
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: Path | None = None
    user: str | None = None
    password: str | None = field(default=None, repr=False)
    credentials_file: Path | None = None
    connect_timeout_s: float | None = None

    def __post_init__(self) -> None:
        if self.mode not in _MODES:
            raise ValueError(f"Zenoh mode must be one of {_MODES}, got {self.mode!r}")
        for name in ("listen", "connect"):
            value = getattr(self, name)
            if isinstance(value, str):
                raise ValueError(f"{name} must be a sequence of locators, got the string {value!r}")
            value = tuple(value)
            for loc in value:
                proto, sep, addr = str(loc).partition("/")
                if not (sep and proto and addr):
                    raise ValueError(
                        f"{name}: {loc!r} is not a Zenoh locator like tcp/127.0.0.1:7447"
                    )
            object.__setattr__(self, name, value)
        if (self.user is None) != (self.password is None):
            raise ValueError("user and password must be given together")
        for name in ("config_file", "credentials_file"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, Path(value))
        if self.connect_timeout_s is not None and not (
            math.isfinite(self.connect_timeout_s) and self.connect_timeout_s >= 0.0
        ):
            raise ValueError(f"connect_timeout_s must be >= 0 s, got {self.connect_timeout_s!r}")

    # -- constructors -------------------------------------------------------------------------

    @classmethod
    def loopback_router(
        cls,
        port: int,
        *,
        credentials_file: Path | str | None = None,
        user: str | None = None,
        password: str | None = None,
    ) -> ZenohSettings:
        """A router listening on ``tcp/127.0.0.1:<port>`` only (use ``PortPlan.zenoh(k)``)."""
        return cls(
            mode="router",
            listen=(_tcp(port),),
            credentials_file=None if credentials_file is None else Path(credentials_file),
            user=user,
            password=password,
        )

    @classmethod
    def loopback_client(
        cls,
        port: int,
        *,
        user: str | None = None,
        password: str | None = None,
        connect_timeout_s: float | None = None,
    ) -> ZenohSettings:
        """A client of the router at ``tcp/127.0.0.1:<port>``; it listens nowhere."""
        return cls(
            mode="client",
            connect=(_tcp(port),),
            user=user,
            password=password,
            connect_timeout_s=connect_timeout_s,
        )

    @classmethod
    def loopback_peer(
        cls,
        connect_ports: Iterable[int] = (),
        *,
        listen_port: int = 0,
        user: str | None = None,
        password: str | None = None,
    ) -> ZenohSettings:
        """A peer listening on ``tcp/127.0.0.1:<listen_port>`` (0: any free port).

        It connects to ``connect_ports`` and, through gossip, to every peer it learns of
        (a full mesh: more CPU than clients of one router for many processes).
        """
        return cls(
            mode="peer",
            listen=(_tcp(listen_port, allow_zero=True),),
            connect=tuple(_tcp(p) for p in connect_ports),
            user=user,
            password=password,
        )

    @classmethod
    def embedded(
        cls,
        port: int,
        *,
        rendezvous: bool,
        user: str | None = None,
        password: str | None = None,
        credentials_file: Path | str | None = None,
    ) -> ZenohSettings:
        """The default topology: one loopback router, everyone else its client.

        Parameters
        ----------
        port
            The router's TCP port, ``PortPlan.zenoh(0)`` for a fleet.
        rendezvous
            True for the one process that hosts the router (``tcpf-fleet router`` or
            ``tcpf-agent --zenoh-router``).
        """
        if rendezvous:
            return cls.loopback_router(
                port, credentials_file=credentials_file, user=user, password=password
            )
        return cls.loopback_client(port, user=user, password=password)

    @classmethod
    def from_file(cls, path: Path | str, *, base: ZenohSettings | None = None) -> ZenohSettings:
        """Settings that use the user's Zenoh JSON5 file ``path`` over ``base``.

        The file is read and checked by Zenoh now. Its ``mode``, if set, becomes
        :attr:`mode`; every key it sets wins over ``base`` when the session is configured.
        ``base`` defaults to a client with no endpoints (a file is then expected to say where
        to connect).

        Raises
        ------
        ConfigError
            Naming the file: it does not exist, is not JSON5/JSON/YAML, or Zenoh rejects it.
        """
        path = Path(path)
        file_cfg = _load_file(path)
        mode = json.loads(file_cfg.get_json("mode"))
        base = base if base is not None else cls(mode="client")
        return replace(base, config_file=path, mode=mode if mode is not None else base.mode)

    def with_credentials(self, user: str, password: str) -> ZenohSettings:
        """These settings with user/password authentication."""
        return replace(self, user=user, password=password)

    def with_password_file(self, user: str, password_file: Path | str) -> ZenohSettings:
        """:meth:`with_credentials`, the password read from ``password_file`` (surrounding
        whitespace stripped); OSError if it cannot be read."""
        password = Path(password_file).read_text(encoding="utf-8").strip()
        return self.with_credentials(user, password)

    # -- the Zenoh configuration --------------------------------------------------------------

    def _defaults(self) -> list[tuple[str, Any]]:
        items: list[tuple[str, Any]] = [
            ("mode", self.mode),
            ("listen/endpoints", list(self.listen)),
            ("connect/endpoints", list(self.connect)),
            ("scouting/multicast/enabled", False),
        ]
        if self.mode != "peer":
            # Routers and clients need not wait for scouting before open() returns.
            items.append(("scouting/delay", 0))
        if self.connect_timeout_s is not None:
            items.append(("connect/timeout_ms", round(self.connect_timeout_s * 1000)))
        if self.user is not None:
            items.append(("transport/auth/usrpwd/user", self.user))
            items.append(("transport/auth/usrpwd/password", self.password))
        if self.credentials_file is not None:
            items.append(("transport/auth/usrpwd/dictionary_file", str(self.credentials_file)))
        return items

    def zenoh_config(self) -> zenoh.Config:
        """The :class:`zenoh.Config` of these settings.

        Without a file: Zenoh's built-in defaults overridden by the fields of these settings
        (multicast scouting off). With a file: the file as written, plus each of those fields
        for which the file leaves Zenoh's built-in default in place (so a file that says
        nothing about ``listen`` still listens only where these settings say, never on
        Zenoh's all-interfaces default).
        """
        if self.config_file is None:
            cfg = zenoh.Config()
            for key, value in self._defaults():
                cfg.insert_json5(key, json.dumps(value))
            return cfg
        cfg = _load_file(self.config_file)
        builtin = zenoh.Config()
        for key, value in self._defaults():
            if cfg.get_json(key) == builtin.get_json(key):
                cfg.insert_json5(key, json.dumps(value))
        return cfg

    def describe(self) -> str:
        """One line for error messages and logs (no password)."""
        parts = [f"mode={self.mode}"]
        if self.listen:
            parts.append("listen=" + ",".join(self.listen))
        if self.connect:
            parts.append("connect=" + ",".join(self.connect))
        if self.config_file is not None:
            parts.append(f"file={self.config_file}")
        if self.user is not None:
            parts.append(f"user={self.user}")
        return " ".join(parts)


def _tcp(port: int, *, allow_zero: bool = False) -> str:
    lo = 0 if allow_zero else 1
    if not isinstance(port, int) or not lo <= port <= 65535:
        raise ValueError(f"TCP port must be in {lo}..65535, got {port!r}")
    return f"tcp/{_LOOPBACK}:{port}"


def _load_file(path: Path) -> zenoh.Config:
    if not path.is_file():
        raise ConfigError(str(path), None, "Zenoh configuration file does not exist")
    try:
        return zenoh.Config.from_file(str(path))
    except zenoh.ZError as exc:
        # Zenoh appends the Rust source location (" at /root/.cargo/..."): drop it.
        text = str(exc).split(" at /", 1)[0].strip()
        raise ConfigError(str(path), None, f"not a valid Zenoh configuration: {text}") from None


class ZenohRouter:
    """A standalone Zenoh router session: the rendezvous point of fleets across hosts.

    What ``zenohd`` is, for hosts that have only the Python wheel (PyPI ships no ``zenohd``).
    It routes every fleet; it subscribes to nothing and decodes nothing. The settings decide
    where it listens (multicast scouting off, as for every tcpf session, unless a JSON5 file
    says otherwise) and whom it admits (``credentials_file``).

    Raises
    ------
    ValueError
        If ``settings.mode`` is not ``"router"`` or it listens nowhere.
    TransportError
        If Zenoh cannot open it (a port in use, an address not on this host).
    """

    def __init__(self, settings: ZenohSettings) -> None:
        if settings.mode != "router":
            raise ValueError(f"a router needs mode 'router', the settings say {settings.mode!r}")
        config = settings.zenoh_config()
        if not json.loads(config.get_json("listen/endpoints")):
            raise ValueError("a router must listen somewhere: give a listen endpoint")
        self.settings = settings
        try:
            self._session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise TransportError(
                f"cannot open the Zenoh router ({settings.describe()}): "
                f"{str(exc).split(' at /', 1)[0]}"
            ) from None

    def listen_endpoints(self) -> list[str]:
        """The endpoints it was configured to listen on."""
        return list(json.loads(self.settings.zenoh_config().get_json("listen/endpoints")))

    def close(self) -> None:
        """Close the session (its clients lose their router)."""
        self._session.close()

    def __enter__(self) -> ZenohRouter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def default_ground_station_id(pid: int | None = None) -> int:
    """A ground-station sender id derived from the process id: ``256 + pid mod 65280``.

    Distinct for concurrent processes on one host (each GCS process needs its own id, since
    receivers order each sender's messages by epoch).
    """
    pid = os.getpid() if pid is None else pid
    return 256 + pid % 65280


# --------------------------------------------------------------------------------------------
# Received messages and counters


@dataclass(frozen=True, slots=True)
class Received(Generic[BodyT]):
    """A validated message as a handler receives it.

    Parameters
    ----------
    envelope
        The decoded header and body.
    key
        The Zenoh key it arrived on.
    received_s
        When it was received, by the session's clock (s).
    """

    envelope: Envelope
    key: str
    received_s: float

    @property
    def header(self) -> Header:
        """The message header (sender id, epoch, sequence, sender's mission time)."""
        return self.envelope.header

    @property
    def body(self) -> BodyT:
        """The message body."""
        return self.envelope.body  # type: ignore[return-value]


@dataclass(frozen=True)
class TransportCounters:
    """What a session received: accepted messages and drops by reason.

    Every data sample, command query and command reply the session receives increments
    exactly one of ``accepted`` or a drop counter (the :class:`~tcpf_core.transport.wire.DropReason`
    of the same name).
    """

    accepted: int = 0
    malformed: int = 0
    wrong_version: int = 0
    unknown_type: int = 0
    wrong_fleet: int = 0
    spoofed_sender: int = 0
    replayed: int = 0
    foreign_key: int = 0
    handler_errors: int = 0
    """Accepted messages whose handler raised (the exception is logged once per handler)."""
    last_drop: str = ""
    """Explanation of the most recent drop (empty if none)."""

    @property
    def dropped(self) -> int:
        """Total of the drop counters."""
        return sum(getattr(self, r.value) for r in DropReason)


CommandHandler = Callable[[Received[Command]], "Reply | Future[Reply]"]
"""Serves one command: return a :class:`Reply`, or a Future completed with one later."""

_QOS: dict[type, dict[str, Any]] = {  # every published message type, with its QoS
    Coord: {"priority": zenoh.Priority.DATA_HIGH, "express": True},
    Telemetry: {"priority": zenoh.Priority.DATA},
    MavlinkFrame: {"priority": zenoh.Priority.DATA, "express": True},
    Event: {"priority": zenoh.Priority.DATA_LOW},
    Pace: {"priority": zenoh.Priority.DATA},
    Latch: {"priority": zenoh.Priority.DATA_HIGH, "express": True},
}


class _Stream:
    """Sequence counter of one ``(sender id, message type)`` stream this process sends."""

    __slots__ = ("lock", "seq")

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.seq = 0


# --------------------------------------------------------------------------------------------
# The session


class FleetSession:
    """A process's Zenoh session for one fleet (one per process; co-hosted agents share it).

    Parameters
    ----------
    fleet
        Fleet name (one key segment, see :func:`tcpf_core.transport.wire.check_fleet_name`).
    settings
        Zenoh configuration.
    clock
        Monotonic clock (s) stamping received messages (waits are bounded in wall time).
    epoch
        This process's epoch (UTC ns); default: the wall clock now. A restarted process must
        use a larger epoch than its predecessor for receivers to accept it.
    ground_station_id
        Sender id (256..65535) this session uses for commands and mission-wide messages;
        default :func:`default_ground_station_id`.
    receive
        Key expressions, relative to ``tcpf/<fleet>/``, of the data subscriber(s): default
        ``("**",)``, the one wildcard subscriber. An agent that needs only γ may pass
        ``("*/coord",)``; ``()`` subscribes to nothing.

    Raises
    ------
    TransportError
        If Zenoh cannot open the session (e.g. no router at a client's endpoint, a port in
        use, authentication refused).
    ConfigError
        If the settings' JSON5 file is unusable.
    """

    def __init__(
        self,
        fleet: str,
        settings: ZenohSettings,
        *,
        clock: Callable[[], float] = time.monotonic,
        epoch: int | None = None,
        ground_station_id: int | None = None,
        receive: Iterable[str] = ("**",),
    ) -> None:
        self.fleet = check_fleet_name(fleet)
        self.settings = settings
        self._prefix = fleet_prefix(fleet)
        self._tag = fleet_tag(fleet)
        self._clock = clock
        self._epoch = time.time_ns() if epoch is None else int(epoch)
        if not 0 <= self._epoch <= 0xFFFF_FFFF_FFFF_FFFF:
            raise ValueError(f"epoch must fit in 64 bits, got {epoch!r}")
        gsid = default_ground_station_id() if ground_station_id is None else ground_station_id
        if not is_ground_station_id(gsid):
            raise ValueError(f"ground_station_id must be in 256..65535, got {gsid!r}")
        self.ground_station_id = gsid
        patterns = []
        for pattern in receive:
            try:
                patterns.append(zenoh.KeyExpr(f"{self._prefix}/{pattern}"))
            except zenoh.ZError:
                raise ValueError(
                    f"receive pattern {pattern!r} does not make a valid key expression under "
                    f"{self._prefix}/ (e.g. '**' or '*/coord')"
                ) from None

        self._closed = False
        self._lock = threading.Lock()  # receive state: guard, counters, handlers
        self._send_lock = threading.Lock()  # publisher cache, streams, tokens, queryables
        self._guard = ReplayGuard()
        self._counts = dict.fromkeys([r.value for r in DropReason], 0)
        self._accepted = 0
        self._handler_errors = 0
        self._last_drop = ""
        self._handlers: dict[type, tuple[Callable[[Received[Any]], None], ...]] = {}
        self._failed_handlers: set[int] = set()
        self._streams: dict[tuple[int, int], _Stream] = {}
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._keys: dict[tuple[Any, ...], str] = {}
        self._routes: dict[str, tuple[int | None, str]] = {}
        self._tokens: dict[int, zenoh.LivelinessToken] = {}
        self._queryables: dict[int, zenoh.Queryable[None]] = {}
        # Commands answered later through a Future: the session owns each query (and its
        # Future) until it is answered, so neither depends on the handler keeping a reference.
        self._pending: dict[int, tuple[Future[Reply], zenoh.Query]] = {}
        self._alive: set[int] = set()
        self._alive_cond = threading.Condition(threading.Lock())
        self._join_cbs: list[Callable[[int], None]] = []
        self._leave_cbs: list[Callable[[int], None]] = []
        # Delivery ledger of the fleet clock (tcpf_core.transport.fleetclock): what this session
        # sent and
        # received, per ledger key ("z:<key under the fleet prefix>", "z:reply/<gs id>").
        self._ledger_sent: dict[str, int] = {}
        self._ledger_received: dict[str, int] = {}
        self._received_cond = threading.Condition(self._lock)
        self._ledger_of: dict[str, str] = {}  # Zenoh key -> ledger key
        # Held delivery (fleet clock): accepted samples wait for deliver_held().
        self._hold = False
        self._held: list[tuple[tuple[int, int, int, int], type, Envelope, str, str, int]] = []
        self._receive_patterns = tuple(patterns)
        self._clock_publishers: dict[str, zenoh.Publisher] = {}
        self._clock_entities: list[Any] = []

        config = settings.zenoh_config()
        try:
            self._session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise TransportError(
                f"cannot open the Zenoh session of fleet {fleet!r} ({settings.describe()}): "
                f"{str(exc).split(' at /', 1)[0]}"
            ) from None
        try:
            self._liveliness_sub = self._session.liveliness().declare_subscriber(
                f"{self._prefix}/*/alive", self._on_token, history=True
            )
            self._subscribers = [
                self._session.declare_subscriber(p, self._on_sample) for p in patterns
            ]
        except Exception:
            self._session.close()
            raise

    # -- lifecycle ----------------------------------------------------------------------------

    @property
    def epoch(self) -> int:
        """This process's current epoch (UTC ns)."""
        return self._epoch

    @property
    def zenoh_id(self) -> str:
        """The Zenoh id of the session."""
        return str(self._session.zid())

    @property
    def closed(self) -> bool:
        """True once :meth:`close` was called."""
        return self._closed

    def close(self) -> None:
        """Withdraw tokens and queryables, undeclare everything and close the session.

        Idempotent. Zenoh's callback threads end with the session.
        """
        with self._send_lock:
            if self._closed:
                return
            self._closed = True
            entities: list[Any] = [*self._tokens.values(), *self._queryables.values()]
            entities += [*self._publishers.values(), *self._subscribers, self._liveliness_sub]
            entities += [*self._clock_publishers.values(), *self._clock_entities]
            self._clock_publishers.clear()
            self._clock_entities.clear()
            self._tokens.clear()
            self._queryables.clear()
            self._publishers.clear()
            pending = list(self._pending.values())
            self._pending.clear()
        for _, query in pending:  # unanswered commands: the querier sees no reply
            with contextlib.suppress(zenoh.ZError):
                query.drop()
        for entity in entities:
            with contextlib.suppress(zenoh.ZError):  # already gone with a closing session
                entity.undeclare()
        self._session.close()
        with self._alive_cond:
            self._alive_cond.notify_all()

    def __enter__(self) -> FleetSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _check_open(self) -> None:
        if self._closed:
            raise TransportError(f"the session of fleet {self.fleet!r} is closed")

    # -- sending ------------------------------------------------------------------------------

    def _header(self, stream: _Stream, sender_id: int, mission_time_s: float) -> Header:
        """Next header of ``stream`` (of ``sender_id``); the caller holds ``stream.lock``."""
        seq = stream.seq
        if seq > _U32:  # 2**32 messages in one stream: move the whole process to a new epoch
            with self._send_lock:
                self._epoch += 1
            seq = 0
        stream.seq = seq + 1
        return Header(self._tag, sender_id, self._epoch, seq, mission_time_s)

    def _stream(self, sender_id: int, msg_type: int) -> _Stream:
        stream = self._streams.get((sender_id, msg_type))
        if stream is None:
            with self._send_lock:
                stream = self._streams.setdefault((sender_id, msg_type), _Stream())
        return stream

    def _publisher(self, key: str, kind: type) -> zenoh.Publisher:
        pub = self._publishers.get(key)
        if pub is None:
            with self._send_lock:
                self._check_open()
                pub = self._publishers.get(key)
                if pub is None:
                    pub = self._session.declare_publisher(
                        key, congestion_control=zenoh.CongestionControl.DROP, **_QOS[kind]
                    )
                    self._publishers[key] = pub
        return pub

    def publish(self, sender_id: int, body: Body, *, mission_time_s: float = math.nan) -> None:
        """Publish ``body`` as sender ``sender_id`` on its key (see :func:`wire.data_key`).

        Parameters
        ----------
        sender_id
            A vehicle id this process speaks for, or this session's ground-station id (for
            uplink MAVLink and mission-wide events).
        body
            A :class:`Coord`, :class:`Telemetry`, :class:`MavlinkFrame`, :class:`Event` or
            :class:`Pace`.
        mission_time_s
            The sender's mission time now (s); NaN before the mission starts.

        Raises
        ------
        ValueError
            If this sender may not publish this body (see
            :func:`tcpf_core.transport.wire.data_key`).
        TransportError
            If the session is closed.
        """
        if self._closed:
            raise TransportError(f"the session of fleet {self.fleet!r} is closed")
        kind = type(body)
        cache = (
            (sender_id, kind, body.vehicle_id, body.direction)
            if kind is MavlinkFrame
            else (sender_id, kind)
        )
        key = self._keys.get(cache)
        if key is None:
            if is_ground_station_id(sender_id) and sender_id != self.ground_station_id:
                raise ValueError(
                    f"this session speaks as ground station {self.ground_station_id}, "
                    f"not {sender_id}"
                )
            key = data_key(self.fleet, sender_id, body)
            self._keys[cache] = key
        pub = self._publisher(key, kind)
        stream = self._stream(sender_id, body.MSG_TYPE)
        ledger = self._ledger_key(key)
        with stream.lock:  # sequence order = publication order
            payload = encode(self._header(stream, sender_id, mission_time_s), body)
            try:
                pub.put(payload)
            except zenoh.ZError as exc:
                self._check_open()
                raise TransportError(f"cannot publish on {key}: {exc}") from None
            sent = self._ledger_sent
            sent[ledger] = sent.get(ledger, 0) + 1

    def publish_coord(
        self, vehicle_id: int, gamma: float, gamma_dot: float, mission_time_s: float
    ) -> None:
        """Shorthand for ``publish(vehicle_id, Coord(gamma, gamma_dot), ...)``."""
        self.publish(vehicle_id, Coord(gamma, gamma_dot), mission_time_s=mission_time_s)

    def publish_mavlink(self, sender_id: int, vehicle_id: int, data: bytes) -> None:
        """Forward raw MAVLink bytes: downlink if ``sender_id`` is the vehicle, else uplink."""
        direction = Direction.DOWN if sender_id == vehicle_id else Direction.UP
        self.publish(sender_id, MavlinkFrame(vehicle_id, direction, bytes(data)))

    # -- receiving ----------------------------------------------------------------------------

    def on(self, kind: type[BodyT], handler: Callable[[Received[BodyT]], None]) -> None:
        """Call ``handler(received)`` for every accepted message of type ``kind``.

        Called from a Zenoh thread (see the module docstring): keep it short. Exceptions are
        caught, counted in ``handler_errors`` and logged once per handler.
        """
        if kind not in _QOS:  # the published message types
            raise ValueError(f"{kind!r} is not a published message type")
        with self._lock:
            self._handlers[kind] = (*self._handlers.get(kind, ()), handler)

    def off(self, kind: type[BodyT], handler: Callable[[Received[BodyT]], None]) -> None:
        """Stop calling ``handler`` for ``kind`` (no error if it was not registered)."""
        with self._lock:
            self._handlers[kind] = tuple(h for h in self._handlers.get(kind, ()) if h != handler)

    def counters(self) -> TransportCounters:
        """A snapshot of the receive counters."""
        with self._lock:
            return TransportCounters(
                accepted=self._accepted,
                handler_errors=self._handler_errors,
                last_drop=self._last_drop,
                **self._counts,
            )

    def _drop(self, reason: DropReason, detail: str) -> None:
        with self._lock:
            self._counts[reason.value] += 1
            self._last_drop = f"{reason.value}: {detail}"

    def _validate(self, payload: bytes, where: str) -> tuple[Envelope | None, str]:
        """Decode and check the fleet tag: ``(envelope, "")``, or count and ``(None, why)``."""
        try:
            env = decode(payload)
        except WireError as exc:
            if isinstance(exc, UnsupportedVersionError):
                reason = DropReason.WRONG_VERSION
            elif isinstance(exc, UnknownTypeError):
                reason = DropReason.UNKNOWN_TYPE
            else:
                reason = DropReason.MALFORMED
            self._drop(reason, f"{where}: {exc}")
            return None, str(exc)
        if env.header.fleet_tag != self._tag:
            why = (
                f"fleet tag {env.header.fleet_tag:#010x}, this fleet's ({self.fleet!r}) is "
                f"{self._tag:#010x}"
            )
            self._drop(DropReason.WRONG_FLEET, f"{where}: {why}")
            return None, why
        return env, ""

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if self._closed:
            return
        key = str(sample.key_expr)
        ledger = self._ledger_key(key)
        # Counted on the ledger once handled (held, handed to the handlers, or dropped), never
        # before: a fleet-clock participant that sees the count reached relies on that.
        if not self._take_sample(sample, key, ledger):
            self._count_received(ledger)

    def _take_sample(self, sample: zenoh.Sample, key: str, ledger: str) -> bool:
        """Validate and hand over (or hold) one sample; True if it was held (and counted)."""
        now = self._clock()
        if sample.kind != zenoh.SampleKind.PUT:
            self._drop(DropReason.FOREIGN_KEY, f"{key}: a DELETE sample")
            return False
        route = self._routes.get(key)
        if route is None:
            route = parse_data_key(self._prefix, key)
            if route is not None:  # valid keys are few (255 vehicles x 6 topics + mission)
                self._routes[key] = route
        if route is None:
            self._drop(DropReason.FOREIGN_KEY, f"{key}: not a tcpf data key")
            return False
        env, _ = self._validate(sample.payload.to_bytes(), key)
        if env is None:
            return False
        problem = route_problem(route[0], route[1], env.header, env.body)
        if problem is not None:
            self._drop(problem[0], f"{key}: {problem[1]}")
            return False
        kind = type(env.body)
        with self._lock:
            why = self._guard.admit(env.body.MSG_TYPE, env.header, route[0] or 0)
            if why is not None:
                self._counts[DropReason.REPLAYED.value] += 1
                self._last_drop = f"replayed: {key}: {why}"
                return False
            self._accepted += 1
            if self._hold:  # held and counted in one step (deliver_held takes the same lock)
                h = env.header
                order = (h.sender_id, int(env.body.MSG_TYPE), h.epoch, h.seq)
                got = self._ledger_received
                arrival = got[ledger] = got.get(ledger, 0) + 1
                self._held.append((order, kind, env, key, ledger, arrival))
                self._received_cond.notify_all()
                return True
            handlers = self._handlers.get(kind, ())
        if handlers:
            rx = Received(env, key, now)
            for handler in handlers:
                try:
                    handler(rx)
                except Exception:
                    self._handler_failed(handler, key)
        return False

    # -- the fleet clock's delivery ledger and held delivery ----------------------------------

    def _ledger_key(self, key: str) -> str:
        """``z:<key relative to the fleet prefix>`` (cached)."""
        lk = self._ledger_of.get(key)
        if lk is None:
            rel = key[len(self._prefix) + 1 :] if key.startswith(self._prefix + "/") else key
            lk = self._ledger_of[key] = "z:" + rel
        return lk

    def _count_received(self, ledger: str, n: int = 1) -> int:
        """Count ``n`` arrivals under ``ledger``; the count now."""
        with self._received_cond:
            got = self._ledger_received
            count = got[ledger] = got.get(ledger, 0) + n
            self._received_cond.notify_all()
            return count

    def ledger_sent(self) -> dict[str, int]:
        """What this session has sent, per ledger key (cumulative): Zenoh publications
        ``z:<key>``, command queries ``z:<v>/cmd``, command replies ``z:reply/<gs id>``."""
        return dict(self._ledger_sent)

    def ledger_received(self) -> dict[str, int]:
        """What this session has received, per ledger key (cumulative; counted on arrival,
        before validation: a malformed sample counts as delivered)."""
        with self._lock:
            return dict(self._ledger_received)

    def consumes(self, ledger_key: str) -> bool:
        """Whether this session receives what is sent under ``ledger_key``: a key its data
        subscribers match, a command key it serves, or the replies to its own commands."""
        if not ledger_key.startswith("z:"):
            return False
        rel = ledger_key[2:]
        if rel == f"reply/{self.ground_station_id}":
            return True
        if rel.endswith("/cmd"):
            head = rel[: -len("/cmd")]
            return head.isdigit() and int(head) in self._queryables
        try:
            ke = zenoh.KeyExpr(f"{self._prefix}/{rel}")
        except zenoh.ZError:
            return False
        return any(p.intersects(ke) for p in self._receive_patterns)

    def wait_received(
        self, satisfied: Callable[[Mapping[str, int]], bool], timeout_s: float
    ) -> bool:
        """Wait until ``satisfied(received counts)`` (called under the receive lock: keep it
        short); False after ``timeout_s`` of wall time."""
        deadline = time.monotonic() + timeout_s
        with self._received_cond:
            while not satisfied(self._ledger_received):
                left = deadline - time.monotonic()
                if left <= 0.0 or self._closed:
                    return False
                self._received_cond.wait(min(left, 0.2))
            return True

    def hold_delivery(self, hold: bool = True) -> None:
        """Hold accepted data samples until :meth:`deliver_held` (the fleet clock's
        participants: what arrives during a phase is handed over at the next one)."""
        with self._lock:
            self._hold = hold
        if not hold:
            self.deliver_held()

    def deliver_held(self, upto: Mapping[str, int] | None = None) -> int:
        """Hand the held samples to their handlers now, in the calling thread, in a fixed
        order (sender, type, epoch, sequence), stamped with the session clock now; how many.

        ``upto`` maps ledger keys to arrival counts: of a key in it, only the samples that
        arrived within that count are handed over (later ones stay held: what a peer sent in
        the phase now under way, while this one works).
        """
        with self._lock:
            held = self._held
            if upto:
                keep = [h for h in held if h[4] in upto and h[5] > upto[h[4]]]
                if keep:
                    held = [h for h in held if not (h[4] in upto and h[5] > upto[h[4]])]
                self._held = keep
            else:
                self._held = []
        if not held:
            return 0
        held.sort(key=lambda h: h[0])
        now = self._clock()
        for _order, kind, env, key, _ledger, _arrival in held:
            handlers = self._handlers.get(kind, ())
            if handlers:
                rx = Received(env, key, now)
                for handler in handlers:
                    try:
                        handler(rx)
                    except Exception:
                        self._handler_failed(handler, key)
        return len(held)

    def _handler_failed(self, handler: Callable[..., Any], key: str) -> None:
        with self._lock:
            self._handler_errors += 1
            first = id(handler) not in self._failed_handlers
            self._failed_handlers.add(id(handler))
        if first:
            _log.exception("handler %r failed on a message from %s", handler, key)

    # -- the fleet clock's own keys (tcpf_core.transport.fleetclock)
    # -------------------------------------

    @property
    def prefix(self) -> str:
        """``tcpf/<fleet>``: the fleet's key prefix."""
        return self._prefix

    def publish_clock(self, key: str, payload: bytes) -> None:
        """Put ``payload`` on a clock key (reliable, real-time priority, express, blocking
        congestion control: a phase or an acknowledgement is never dropped)."""
        pub = self._clock_publishers.get(key)
        if pub is None:
            with self._send_lock:
                self._check_open()
                pub = self._clock_publishers.get(key)
                if pub is None:
                    pub = self._session.declare_publisher(
                        key,
                        congestion_control=zenoh.CongestionControl.BLOCK,
                        priority=zenoh.Priority.REAL_TIME,
                        express=True,
                    )
                    self._clock_publishers[key] = pub
        try:
            pub.put(payload)
        except zenoh.ZError as exc:
            self._check_open()
            raise TransportError(f"cannot publish on {key}: {exc}") from None

    def subscribe_clock(self, key_expr: str, callback: Callable[[str, bytes], None]) -> None:
        """Call ``callback(key, payload)`` (from a Zenoh thread) for every sample on the
        clock keys matching ``key_expr``."""

        def on_sample(sample: zenoh.Sample) -> None:
            if not self._closed and sample.kind == zenoh.SampleKind.PUT:
                callback(str(sample.key_expr), sample.payload.to_bytes())

        # Called on Zenoh's own thread (not through a Python thread of its own): the clock's
        # callbacks are short, and a thread hop per phase is latency the whole fleet waits.
        handler = zenoh.handlers.Callback(on_sample, indirect=False)
        with self._send_lock:
            self._check_open()
            self._clock_entities.append(self._session.declare_subscriber(key_expr, handler))

    def declare_clock_token(self, key: str) -> Callable[[], None]:
        """Declare a liveliness token on a clock key; returns its withdrawal."""
        with self._send_lock:
            self._check_open()
            token = self._session.liveliness().declare_token(key)
            self._clock_entities.append(token)

        def withdraw() -> None:
            with self._send_lock:
                if token in self._clock_entities:
                    self._clock_entities.remove(token)
                else:
                    return
            with contextlib.suppress(zenoh.ZError):
                token.undeclare()

        return withdraw

    def watch_clock_tokens(self, key_expr: str, callback: Callable[[str, bool], None]) -> None:
        """Call ``callback(key, alive)`` (from a Zenoh thread) when a clock token matching
        ``key_expr`` appears or goes; tokens that exist already are reported first."""

        def on_token(sample: zenoh.Sample) -> None:
            if not self._closed:
                callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        with self._send_lock:
            self._check_open()
            self._clock_entities.append(
                self._session.liveliness().declare_subscriber(key_expr, on_token, history=True)
            )

    def serve_clock_info(self, key: str, answer: Callable[[], bytes]) -> None:
        """Answer queries on a clock key with ``answer()``."""

        def on_query(query: zenoh.Query) -> None:
            try:
                query.reply(key, answer())
            except Exception:
                _log.exception("cannot answer a clock query on %s", key)
            finally:
                query.drop()

        with self._send_lock:
            self._check_open()
            self._clock_entities.append(self._session.declare_queryable(key, on_query))

    def query_clock_info(self, key: str, timeout_s: float) -> bytes | None:
        """The first answer to a query on a clock key, or None (nobody answers)."""
        self._check_open()
        for reply in self._session.get(key, timeout=timeout_s):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
        return None

    # -- liveliness ---------------------------------------------------------------------------

    def declare_alive(self, sender_id: int) -> None:
        """Declare the liveliness token ``tcpf/<fleet>/<sender_id>/alive``.

        One per co-hosted agent (and optionally one for a ground station); it disappears
        when :meth:`undeclare_alive` or :meth:`close` is called, or when the process dies.
        """
        key = alive_key(self.fleet, sender_id)
        with self._send_lock:
            self._check_open()
            if sender_id in self._tokens:
                raise ValueError(f"sender {sender_id} is already declared alive by this session")
            self._tokens[sender_id] = self._session.liveliness().declare_token(key)

    def undeclare_alive(self, sender_id: int) -> None:
        """Withdraw this session's token for ``sender_id``."""
        with self._send_lock:
            token = self._tokens.pop(sender_id, None)
        if token is None:
            raise ValueError(f"sender {sender_id} is not declared alive by this session")
        token.undeclare()

    def _on_token(self, sample: zenoh.Sample) -> None:
        if self._closed:
            return
        sender = parse_alive_key(self._prefix, str(sample.key_expr))
        if sender is None:
            self._drop(DropReason.FOREIGN_KEY, f"{sample.key_expr}: not a tcpf liveliness key")
            return
        joined = sample.kind == zenoh.SampleKind.PUT
        with self._alive_cond:
            changed = (sender not in self._alive) if joined else (sender in self._alive)
            if joined:
                self._alive.add(sender)
            else:
                self._alive.discard(sender)
            callbacks = tuple(self._join_cbs if joined else self._leave_cbs)
            self._alive_cond.notify_all()
        if changed:
            for cb in callbacks:
                try:
                    cb(sender)
                except Exception:
                    _log.exception("liveliness callback %r failed for sender %d", cb, sender)

    def alive(self) -> frozenset[int]:
        """Ids of the vehicles (1..255) whose token is currently seen."""
        with self._alive_cond:
            return frozenset(i for i in self._alive if is_vehicle_id(i))

    def alive_ground_stations(self) -> frozenset[int]:
        """Ids of the ground stations (256..65535) whose token is currently seen."""
        with self._alive_cond:
            return frozenset(i for i in self._alive if is_ground_station_id(i))

    def on_join(self, callback: Callable[[int], None], *, current: bool = True) -> None:
        """Call ``callback(sender_id)`` when a token appears (from a Zenoh thread).

        With ``current``, it is called at once for every sender already alive, so that no
        join is missed between :meth:`alive` and the registration.
        """
        with self._alive_cond:
            self._join_cbs.append(callback)
            present = sorted(self._alive) if current else []
        for sender in present:
            callback(sender)

    def on_leave(self, callback: Callable[[int], None]) -> None:
        """Call ``callback(sender_id)`` when a token disappears (from a Zenoh thread)."""
        with self._alive_cond:
            self._leave_cbs.append(callback)

    def _wait_alive(self, predicate: Callable[[set[int]], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s  # a bound in wall time (the session clock
        with self._alive_cond:  # may be the fleet clock, which stands still while we wait)
            while not predicate(self._alive):
                remaining = deadline - time.monotonic()
                if remaining <= 0.0 or self._closed:
                    return False
                self._alive_cond.wait(min(remaining, 0.1))
            return True

    def wait_alive(self, sender_ids: Iterable[int], timeout_s: float) -> bool:
        """Wait until every id of ``sender_ids`` is alive; False if ``timeout_s`` passes."""
        wanted = set(sender_ids)
        return self._wait_alive(lambda alive: wanted <= alive, timeout_s)

    def wait_gone(self, sender_ids: Iterable[int], timeout_s: float) -> bool:
        """Wait until no id of ``sender_ids`` is alive; False if ``timeout_s`` passes."""
        gone = set(sender_ids)
        return self._wait_alive(lambda alive: not (gone & alive), timeout_s)

    def refresh_alive(self, timeout_s: float = 1.0) -> frozenset[int]:
        """Ask the network which tokens exist now (a liveliness query); return alive vehicles.

        The subscriber's view can lag just after the session opens; this query answers once
        every router and peer has replied, and adds what it finds to the view.
        """
        self._check_open()
        found: set[int] = set()
        for reply in self._session.liveliness().get(f"{self._prefix}/*/alive", timeout=timeout_s):
            if reply.ok is not None:
                sender = parse_alive_key(self._prefix, str(reply.ok.key_expr))
                if sender is not None:
                    found.add(sender)
        with self._alive_cond:
            self._alive |= found
            self._alive_cond.notify_all()
        return self.alive()

    # -- commands: serving --------------------------------------------------------------------

    def serve_commands(self, vehicle_id: int, handler: CommandHandler) -> None:
        """Answer commands for ``vehicle_id`` (queryable ``tcpf/<fleet>/<id>/cmd``).

        ``handler(received)`` is called from a Zenoh thread with each valid command and
        returns a :class:`Reply`, or a :class:`concurrent.futures.Future` that the agent's
        loop completes with one (the reply is sent when it does). An exception, or a Future
        that fails, becomes a FAILED reply with the error text; a request that cannot be
        decoded or fails validation (fleet, sender, replay, wildcard key) gets BAD_REQUEST.
        Every reply's message names the vehicle.

        Call it before :meth:`declare_alive` for the same vehicle: a ground station may
        command a vehicle as soon as it sees its token.
        """
        key = command_key(self.fleet, vehicle_id)
        with self._send_lock:
            self._check_open()
            if vehicle_id in self._queryables:
                raise ValueError(f"vehicle {vehicle_id} already serves commands in this session")
            self._queryables[vehicle_id] = self._session.declare_queryable(
                key, lambda query: self._on_query(vehicle_id, key, handler, query)
            )

    def _send_reply(
        self,
        vehicle_id: int,
        key: str,
        query: zenoh.Query,
        reply: Reply,
        querier: int | None = None,
    ) -> None:
        prefix = f"vehicle {vehicle_id}: "
        if not reply.message.startswith(prefix):
            reply = replace(reply, message=_clip(prefix + reply.message))
        try:
            stream = self._stream(vehicle_id, MsgType.REPLY)
            with stream.lock:
                header = self._header(stream, vehicle_id, math.nan)
                query.reply(key, encode(header, reply))
                if querier is not None:  # a validated command: its ground station counts it
                    ledger = f"z:reply/{querier}"
                    self._ledger_sent[ledger] = self._ledger_sent.get(ledger, 0) + 1
        except zenoh.ZError as exc:
            if not self._closed:
                _log.warning("cannot reply to a command on %s: %s", key, exc)
        finally:
            query.drop()

    def _on_query(
        self, vehicle_id: int, key: str, handler: CommandHandler, query: zenoh.Query
    ) -> None:
        if self._closed:
            query.drop()
            return
        try:
            self._take_query(vehicle_id, key, handler, query)
        finally:  # counted once the handler has it (or it was refused)
            self._count_received(self._ledger_key(key))

    def _take_query(
        self, vehicle_id: int, key: str, handler: CommandHandler, query: zenoh.Query
    ) -> None:
        now = self._clock()

        def bad(reason: DropReason | None, text: str, code: Any = None) -> None:
            if reason is not None:
                self._drop(reason, f"{key}: {text}")
            self._send_reply(vehicle_id, key, query, Reply(ReplyStatus.BAD_REQUEST, code, text))

        if str(query.key_expr) != key:
            bad(
                DropReason.FOREIGN_KEY,
                f"command query on {query.key_expr}: address one vehicle's key exactly",
            )
            return
        payload = query.payload
        if payload is None:
            bad(DropReason.MALFORMED, "command query without a payload")
            return
        env, why = self._validate(payload.to_bytes(), key)
        if env is None:
            bad(None, f"invalid command: {why}")
            return
        header, cmd = env.header, env.body
        if not isinstance(cmd, Command):
            bad(DropReason.FOREIGN_KEY, f"{cmd.MSG_TYPE.name} message sent as a command")
            return
        if not is_ground_station_id(header.sender_id):
            bad(
                DropReason.SPOOFED_SENDER,
                f"command from sender {header.sender_id}: only ground stations (256..65535) "
                "may command",
                cmd.code,
            )
            return
        with self._lock:
            why = self._guard.admit(MsgType.COMMAND, header, vehicle_id)
            if why is None:
                self._accepted += 1
        if why is not None:
            bad(DropReason.REPLAYED, f"{cmd.describe()} rejected: {why}", cmd.code)
            return
        querier = header.sender_id
        try:
            result = handler(Received(env, key, now))
        except Exception as exc:
            self._send_reply(vehicle_id, key, query, _failed(cmd, exc), querier)
            return
        if isinstance(result, Future):
            with self._send_lock:
                if self._closed:
                    query.drop()
                    return
                self._pending[id(result)] = (result, query)

            def done(fut: Future[Reply]) -> None:
                with self._send_lock:
                    owned = self._pending.pop(id(fut), None) is not None
                if owned:  # not already dropped by close()
                    self._send_reply(vehicle_id, key, query, _from_future(cmd, fut), querier)

            result.add_done_callback(done)
            return
        if not isinstance(result, Reply):
            result = Reply(
                ReplyStatus.FAILED,
                cmd.code,
                f"command handler returned {type(result).__name__}, expected a Reply",
            )
        self._send_reply(vehicle_id, key, query, result, querier)

    # -- commands: sending --------------------------------------------------------------------

    def command(
        self,
        targets: Iterable[int],
        cmd: Command,
        *,
        timeout_s: float = 2.0,
        mission_time_s: float = math.nan,
    ) -> dict[int, Reply]:
        """Send ``cmd`` to every vehicle of ``targets`` at once; wait for the replies.

        Returns ``{vehicle_id: Reply}`` for every target: the vehicle's reply; TIMEOUT if it
        did not answer within ``timeout_s``; UNKNOWN_VEHICLE if no token of it is alive;
        FAILED if its answer was invalid or several agents answered for it.
        """
        return self.command_async(
            targets, cmd, timeout_s=timeout_s, mission_time_s=mission_time_s
        ).result()

    def command_async(
        self,
        targets: Iterable[int],
        cmd: Command,
        *,
        timeout_s: float = 2.0,
        mission_time_s: float = math.nan,
    ) -> Future[dict[int, Reply]]:
        """:meth:`command` without waiting: the queries are out when this returns; the
        Future completes (from a Zenoh thread) once every query has ended, with the replies.

        A caller on the fleet clock waits for the Future tick by tick. The replies to its
        commands are on the delivery ledger (``z:reply/<its id>``), counted as each query
        ends, after the Future is complete when it is the last: so the tick at which the
        caller sees the Future done does not depend on the machine's load.
        """
        self._check_open()
        ids = sorted(set(targets))
        for v in ids:
            if not is_vehicle_id(v):
                raise ValueError(f"vehicle ids are 1..255, got {v!r}")
        if not math.isfinite(timeout_s) or timeout_s <= 0.0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s!r}")
        alive = self.alive()
        if not set(ids) <= alive:
            alive = self.refresh_alive(min(timeout_s, 1.0))
        if not set(ids) <= alive:
            # Just after a client opens, the query can run before its link to the router is
            # up and come back empty; the liveliness subscriber's history then catches up.
            self.wait_alive(set(ids) - alive, min(timeout_s, 1.0))
            alive = self.alive()
        fut: Future[dict[int, Reply]] = Future()
        results: dict[int, Reply] = {}
        asked = [v for v in ids if v in alive]
        for v in ids:
            if v not in alive:
                results[v] = Reply(
                    ReplyStatus.UNKNOWN_VEHICLE,
                    cmd.code,
                    f"vehicle {v}: no agent of that vehicle is alive in fleet {self.fleet!r}",
                )
        state = {"left": len(asked)}
        lock = threading.Lock()
        reply_key = f"z:reply/{self.ground_station_id}"

        def finish() -> None:
            if not fut.done():
                fut.set_result({v: results[v] for v in ids})

        def handler(v: int) -> Any:
            got: list[zenoh.Reply] = []

            def on_drop() -> None:  # the query has ended: every reply is in ``got``
                answered = sum(1 for r in got if r.ok is not None)
                reply = self._collect(v, cmd, got, timeout_s)
                with lock:
                    results[v] = reply
                    state["left"] -= 1
                    last = state["left"] == 0
                if last:
                    finish()
                self._count_received(reply_key, answered)

            return zenoh.handlers.Callback(got.append, on_drop)

        gs = self.ground_station_id
        for v in asked:
            stream = self._stream(gs, MsgType.COMMAND)
            key = command_key(self.fleet, v)
            ledger = self._ledger_key(key)
            with stream.lock:  # sequence order = sending order, also across threads
                payload = encode(self._header(stream, gs, mission_time_s), cmd)
                self._session.get(
                    key,
                    handler(v),
                    payload=payload,
                    timeout=timeout_s,
                    target=zenoh.QueryTarget.ALL,
                    consolidation=zenoh.ConsolidationMode.NONE,
                )
                self._ledger_sent[ledger] = self._ledger_sent.get(ledger, 0) + 1
        if not asked:
            finish()
        return fut

    def command_all(self, cmd: Command, *, timeout_s: float = 2.0) -> dict[int, Reply]:
        """:meth:`command` to every vehicle alive now (after :meth:`refresh_alive`)."""
        return self.command(self.refresh_alive(min(timeout_s, 1.0)), cmd, timeout_s=timeout_s)

    def _collect(
        self, vehicle: int, cmd: Command, replies: list[zenoh.Reply], timeout_s: float
    ) -> Reply:
        answers: list[Reply] = []
        errors: list[str] = []
        key = command_key(self.fleet, vehicle)
        for r in replies:
            if r.ok is None:
                errors.append(r.err.payload.to_bytes().decode("utf-8", "replace"))
                continue
            env, why = self._validate(r.ok.payload.to_bytes(), f"reply on {key}")
            if env is None:
                errors.append(f"invalid reply: {why}")
            elif not isinstance(env.body, Reply):
                self._drop(DropReason.FOREIGN_KEY, f"{key}: {env.body.MSG_TYPE.name} as a reply")
                errors.append(f"a {env.body.MSG_TYPE.name} message instead of a reply")
            elif env.header.sender_id != vehicle:
                self._drop(
                    DropReason.SPOOFED_SENDER,
                    f"{key}: reply from sender {env.header.sender_id}",
                )
                errors.append(f"a reply from sender {env.header.sender_id}")
            else:
                with self._lock:
                    self._accepted += 1
                answers.append(env.body)
        what = cmd.describe()
        if len(answers) == 1:
            return answers[0]
        if len(answers) > 1:
            detail = "; ".join(f"{a.status.name}: {a.message}" for a in answers)
            return Reply(
                ReplyStatus.FAILED,
                cmd.code,
                _clip(
                    f"vehicle {vehicle}: {len(answers)} agents answered {what} "
                    f"(is vehicle id {vehicle} configured twice?): {detail}"
                ),
            )
        if any(e.strip().lower() == "timeout" for e in errors):
            return Reply(
                ReplyStatus.TIMEOUT,
                cmd.code,
                f"vehicle {vehicle}: no answer to {what} within {timeout_s:g} s",
            )
        if not errors:
            return Reply(
                ReplyStatus.TIMEOUT,
                cmd.code,
                f"vehicle {vehicle}: no command server answered {what} (its agent is alive "
                "but serves no commands)",
            )
        return Reply(
            ReplyStatus.FAILED,
            cmd.code,
            _clip(f"vehicle {vehicle}: {what} failed: " + "; ".join(errors)),
        )


def _clip(text: str, limit: int = 3000) -> str:
    raw = text.encode()
    if len(raw) <= limit:
        return text
    return raw[:limit].decode("utf-8", "ignore") + " …"


def _failed(cmd: Command, exc: BaseException) -> Reply:
    return Reply(
        ReplyStatus.FAILED,
        cmd.code,
        _clip(f"{cmd.describe()} failed: {type(exc).__name__}: {exc}"),
    )


def _from_future(cmd: Command, fut: Future[Reply]) -> Reply:
    if fut.cancelled():
        return Reply(ReplyStatus.FAILED, cmd.code, f"{cmd.describe()} was cancelled")
    exc = fut.exception()
    if exc is not None:
        return _failed(cmd, exc)
    result = fut.result()
    if not isinstance(result, Reply):
        return Reply(
            ReplyStatus.FAILED,
            cmd.code,
            f"command handler completed with {type(result).__name__}, expected a Reply",
        )
    return result
