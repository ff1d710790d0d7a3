"""The MQTT bus: :class:`Bus` over a real broker with aiomqtt 2.5 (paho-mqtt 2).

Source: reference/autopilot-and-ecosystem.md section 6.1 (aiomqtt 2.5.1 API: one
``async with Client(...)`` per connection, ``client.messages`` iterator, ``Will``, no automatic
reconnect, so "wrap the ``async with`` in a retry loop"; keep the client behind our own small
interface so the aiomqtt 3 move stays local) and section 6.3 (retained status with a ``lost``
last will, after Homie's ``$state``). Protocol MQTT 3.1.1.

Semantics (docs/mqtt.md "Reconnect and queueing"):

* A background task connects, and on any failure waits ``reconnect_min_s`` doubling up to
  ``reconnect_max_s`` (with jitter, on the injected :class:`~companion.clock.Clock`) and
  connects again, forever, until the bus is closed. Every subscription is re-sent after a
  reconnect, and the last retained status is re-published (replacing a ``lost`` will).
* ``publish`` never waits for the network. QoS >= 1 messages go to an outbox that survives
  disconnects and is sent in order after reconnecting; a message leaves the outbox only when
  the broker acknowledged it (at-least-once: one may be sent twice around a disconnect).
  QoS 0 messages published while disconnected are dropped and counted (they are streams;
  a late pose is useless). The outbox is bounded by ``outbox_max``: when full, the oldest
  QoS 0 item goes first, then the oldest QoS 1 item (counted as dropped).
* ``clean_session = false`` with a fixed client id (default ``companion-<vehicle>``) makes
  the broker keep this client's QoS 1 subscriptions and queue their messages while it is
  away, so requests and commands sent to a briefly disconnected vehicle are not lost.
* With a ``vehicle_id`` the connection carries a last will: a retained QoS 1
  ``Status(state="lost")`` on ``fleet/<vehicle>/status``, stamped at connect time.

Network timeouts (``connect_timeout_s``) are wall seconds; backoff delays use the clock.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import random
import secrets
import socket
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Annotated, Any, Self
from urllib.parse import parse_qs, unquote, urlsplit

import aiomqtt
import msgspec

from companion.clock import REAL_TIME, Clock
from companion.config import convert_struct, load_struct, packaged_params
from companion.errors import ConfigError
from companion.messaging.bus import (
    Subscription,
    _encode_for_publish,
    status_topic,
    topic_matches,
    validate_topic,
)
from companion.messaging.schema import (
    BusStats,
    Message,
    MessageKind,
    Status,
    ValidationParams,
    Validator,
    encode_message,
    now_utc_s,
)

__all__ = ["MqttParams", "MqttBus", "load_mqtt_params", "mqtt_params_from_url"]

_LOG = logging.getLogger(__name__)

_Port = Annotated[int, msgspec.Meta(ge=1, le=65535)]
_Positive = Annotated[float, msgspec.Meta(gt=0)]
_QoS = Annotated[int, msgspec.Meta(ge=0, le=2)]


class MqttParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """Broker connection and bus behaviour (TOML table ``[mqtt]``; every default is
    documented in ``companion/params/mqtt.toml``)."""

    host: str = "127.0.0.1"
    port: _Port = 1883
    tls: bool = False
    ca_path: str | None = None
    cert_path: str | None = None
    key_path: str | None = None
    tls_insecure: bool = False
    username: str | None = None
    password: str | None = None
    client_id: str | None = None
    clean_session: bool = False
    keepalive_s: Annotated[int, msgspec.Meta(ge=1, le=65535)] = 30
    connect_timeout_s: _Positive = 10.0
    reconnect_min_s: _Positive = 0.5
    reconnect_max_s: _Positive = 30.0
    reconnect_factor: Annotated[float, msgspec.Meta(ge=1.0)] = 2.0
    reconnect_jitter: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.1
    outbox_max: Annotated[int, msgspec.Meta(ge=1)] = 10000
    inbox_max: Annotated[int, msgspec.Meta(ge=1)] = 1000
    qos: dict[MessageKind, _QoS] = {}
    validation: ValidationParams = msgspec.field(default_factory=ValidationParams)

    def __post_init__(self) -> None:
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ValueError("reconnect_max_s must be >= reconnect_min_s")
        if (self.cert_path is None) != (self.key_path is None):
            raise ValueError("cert_path and key_path go together")

    @property
    def url(self) -> str:
        """``mqtt://host:port`` / ``mqtts://host:port`` (no credentials), for messages."""
        return f"{'mqtts' if self.tls else 'mqtt'}://{self.host}:{self.port}"


def load_mqtt_params(path: str | Path | None = None, *, table: str = "mqtt") -> MqttParams:
    """Load ``[mqtt]`` from ``path`` (None: the packaged defaults, params/mqtt.toml)."""
    return load_struct(path or packaged_params("mqtt.toml"), MqttParams, table=table)


_BOOL_WORDS = {"1": True, "true": True, "yes": True, "0": False, "false": False, "no": False}


def mqtt_params_from_url(url: str, base: MqttParams | None = None) -> MqttParams:
    """Parse ``mqtt://[user[:pass]@]host[:port][?key=value...]`` or ``mqtts://...``.

    ``mqtts`` turns on TLS (default port 8883, else 1883). Query keys: ``client_id``,
    ``ca``, ``cert``, ``key``, ``insecure``, ``clean_session``, ``keepalive``. Other fields
    come from ``base`` (default :class:`MqttParams`). Raises :class:`ConfigError`."""
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError as exc:
        raise ConfigError(f"bad broker URL {url!r}: {exc}") from None
    if parts.scheme not in ("mqtt", "mqtts", "tcp", "ssl"):
        raise ConfigError(f"bad broker URL {url!r}: scheme must be mqtt:// or mqtts://")
    if not parts.hostname:
        raise ConfigError(f"bad broker URL {url!r}: no host")
    if parts.path not in ("", "/") or parts.fragment:
        raise ConfigError(f"bad broker URL {url!r}: unexpected path {parts.path!r}")
    tls = parts.scheme in ("mqtts", "ssl")
    data: dict[str, Any] = msgspec.to_builtins(base or MqttParams())
    data.update(host=parts.hostname, port=port or (8883 if tls else 1883), tls=tls)
    if parts.username is not None:
        data["username"] = unquote(parts.username)
        data["password"] = unquote(parts.password) if parts.password is not None else None
    keys = {
        "client_id": "client_id",
        "ca": "ca_path",
        "cert": "cert_path",
        "key": "key_path",
        "insecure": "tls_insecure",
        "clean_session": "clean_session",
        "keepalive": "keepalive_s",
    }
    for key, values in parse_qs(parts.query, keep_blank_values=True).items():
        if key not in keys:
            raise ConfigError(f"bad broker URL {url!r}: unknown option {key!r}")
        value: Any = values[-1]
        if key in ("insecure", "clean_session"):
            if value.lower() not in _BOOL_WORDS:
                raise ConfigError(f"bad broker URL {url!r}: {key} must be true or false")
            value = _BOOL_WORDS[value.lower()]
        data[keys[key]] = value
    try:
        return convert_struct(data, MqttParams, source=f"broker URL {url!r}")
    except ValueError as exc:  # __post_init__ checks
        raise ConfigError(f"bad broker URL {url!r}: {exc}") from None


@dataclass(slots=True, eq=False)
class _Outgoing:
    topic: str
    payload: bytes
    qos: int
    retain: bool


class MqttBus:
    """:class:`~companion.messaging.bus.Bus` on an MQTT broker (aiomqtt), reconnecting forever.

    Usage::

        async with MqttBus(params, vehicle_id="uav1") as bus:
            await bus.wait_connected(5.0)
            async with bus.subscribe(topic_filter("command", "uav1")) as sub:
                await send(bus, status)
                async for topic, message in sub: ...

    Args:
        params: broker and behaviour (:class:`MqttParams`).
        vehicle_id: this bus speaks for that vehicle: last will on its status topic and
            default client id ``companion-<vehicle_id>``. None for a ground station.
        last_will: set the ``lost`` last will (needs ``vehicle_id``).
        clock: backoff delays sleep on it.
        wall: UTC epoch seconds, for message freshness and the will's ``ts``.
    """

    def __init__(
        self,
        params: MqttParams | None = None,
        *,
        vehicle_id: str | None = None,
        last_will: bool = True,
        clock: Clock = REAL_TIME,
        wall: Callable[[], float] = now_utc_s,
    ) -> None:
        self.params = params if params is not None else MqttParams()
        self.vehicle_id = vehicle_id
        self._last_will = last_will and vehicle_id is not None
        self._clock = clock
        self._wall = wall
        self.validator = Validator(self.params.validation, wall=wall)
        clean = self.params.clean_session
        client_id = self.params.client_id
        if client_id is None:
            if vehicle_id is not None:
                client_id = f"companion-{vehicle_id}"
            else:  # an anonymous client cannot have a persistent session
                client_id = f"companion-{secrets.token_hex(6)}"
                clean = True
        self.client_id = client_id
        self._clean_session = clean
        self._rng = random.Random()

        self.connected = asyncio.Event()
        """Set while a connection is up."""
        self.last_error: str | None = None
        """Why the last connection attempt or connection failed (None before any failure)."""
        self.connects = 0
        self.reconnects = 0
        self.connect_failures = 0
        self.published = 0
        self.received = 0
        self.dropped = 0

        self._subs: list[Subscription] = []
        self._filters: dict[str, int] = {}
        self._outbox: collections.deque[_Outgoing] = collections.deque()
        self._outbox_nonempty = asyncio.Event()
        self._idle = asyncio.Event()
        self._idle.set()
        self._last_retained: dict[str, bytes] = {}
        self._client: aiomqtt.Client | None = None
        self._stop = asyncio.Event()
        self._closed = False
        self._task: asyncio.Task[None] | None = None
        self._disconnected = asyncio.Event()
        self._disconnected.set()

    # -- lifecycle -------------------------------------------------------------------------
    async def __aenter__(self) -> Self:
        self.start()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    def start(self) -> None:
        """Start the connection task (``async with`` does this)."""
        if self._task is None:
            self._task = asyncio.create_task(self._run(), name=f"mqtt-bus-{self.client_id}")

    async def close(self, *, flush_timeout_s: float = 2.0) -> None:
        """Send what is queued (up to ``flush_timeout_s`` wall seconds, if connected), then
        disconnect cleanly (no last will) and end every subscription."""
        if self._closed:
            return
        if self.connected.is_set() and flush_timeout_s > 0:
            await self.flush(flush_timeout_s)
        self._closed = True
        self._stop.set()
        if self._task is not None:
            try:
                await asyncio.wait_for(
                    asyncio.shield(self._task), self.params.connect_timeout_s + 1.0
                )
            except TimeoutError:
                self._task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await self._task
        for sub in list(self._subs):
            sub._close_local()
        self._subs.clear()

    async def wait_connected(self, timeout_s: float | None = None) -> bool:
        """Wait up to ``timeout_s`` wall seconds for a connection; True if connected."""
        try:
            await asyncio.wait_for(self.connected.wait(), timeout_s)
        except TimeoutError:
            return False
        return True

    async def wait_disconnected(self, timeout_s: float | None = None) -> bool:
        """Wait up to ``timeout_s`` wall seconds until no connection is up."""
        try:
            await asyncio.wait_for(self._disconnected.wait(), timeout_s)
        except TimeoutError:
            return False
        return True

    async def flush(self, timeout_s: float | None = None) -> bool:
        """Wait until the outbox is empty and acknowledged; True if it got empty in time."""
        try:
            await asyncio.wait_for(self._idle.wait(), timeout_s)
        except TimeoutError:
            return False
        return True

    def abort_connection(self) -> None:
        """Fault injection: cut the TCP connection without an MQTT DISCONNECT (the broker
        then publishes the last will); the bus reconnects as after any network loss."""
        client = self._client
        if client is None:
            return
        sock = client._client.socket()
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)  # type: ignore[attr-defined]

    # -- Bus API ---------------------------------------------------------------------------
    async def publish(
        self,
        topic: str,
        message: Message,
        *,
        qos: int | None = None,
        retain: bool | None = None,
    ) -> None:
        payload, qos, retain = _encode_for_publish(
            topic, message, qos, retain, self.params.qos, self.params.validation.max_bytes
        )
        await self.publish_raw(topic, payload, qos=qos, retain=retain)

    async def publish_raw(
        self, topic: str, payload: bytes, *, qos: int = 0, retain: bool = False
    ) -> None:
        validate_topic(topic)
        if self._closed:
            raise RuntimeError("bus is closed")
        if qos == 0 and not self.connected.is_set():
            self.dropped += 1
            return
        if len(self._outbox) >= self.params.outbox_max:
            self._drop_one()
        self._outbox.append(_Outgoing(topic, bytes(payload), qos, retain))
        self._idle.clear()
        self._outbox_nonempty.set()

    def subscribe(
        self, topic_filter: str, *, qos: int | None = None, maxsize: int | None = None
    ) -> Subscription:
        return Subscription(
            self, topic_filter, 1 if qos is None else qos, maxsize or self.params.inbox_max
        )

    def stats(self) -> BusStats:
        return BusStats(
            connected=self.connected.is_set(),
            published=self.published,
            received=self.received,
            dropped=self.dropped + sum(s.dropped for s in self._subs),
            reconnects=self.reconnects,
            rejected=self.validator.rejected_counts(),
        )

    def outbox_size(self) -> int:
        return len(self._outbox)

    # -- subscriptions (called by Subscription) ---------------------------------------------
    async def _attach(self, sub: Subscription) -> None:
        if self._closed:
            sub._close_local()
            return
        self._subs.append(sub)
        previous = self._filters.get(sub.topic_filter)
        if previous is not None and previous >= sub.qos:
            return
        self._filters[sub.topic_filter] = sub.qos
        client = self._client
        if client is not None:
            try:
                await client.subscribe(sub.topic_filter, sub.qos)
            except aiomqtt.MqttError as exc:  # re-sent after the reconnect
                _LOG.info("subscribe %s deferred: %s", sub.topic_filter, exc)

    async def _detach(self, sub: Subscription) -> None:
        if sub in self._subs:
            self._subs.remove(sub)
        if any(s.topic_filter == sub.topic_filter for s in self._subs):
            return
        self._filters.pop(sub.topic_filter, None)
        client = self._client
        if client is not None and not self._closed:
            with contextlib.suppress(aiomqtt.MqttError):
                await client.unsubscribe(sub.topic_filter)

    def _count_drop(self) -> None:
        pass  # per-subscription drops are summed in stats()

    # -- internals -------------------------------------------------------------------------
    def _drop_one(self) -> None:
        for i, item in enumerate(self._outbox):
            if item.qos == 0:
                del self._outbox[i]
                break
        else:
            self._outbox.popleft()
        self.dropped += 1

    def _purge_qos0(self) -> None:
        kept = [item for item in self._outbox if item.qos > 0]
        self.dropped += len(self._outbox) - len(kept)
        self._outbox = collections.deque(kept)
        if not self._outbox:
            self._outbox_nonempty.clear()
            self._idle.set()

    def _will(self) -> aiomqtt.Will | None:
        if not self._last_will or self.vehicle_id is None:
            return None
        lost = Status(
            vehicle_id=self.vehicle_id,
            state="lost",
            ts=self._wall(),
            detail="connection to the companion computer lost (last will)",
        )
        return aiomqtt.Will(status_topic(self.vehicle_id), encode_message(lost), 1, True)

    def _make_client(self) -> aiomqtt.Client:
        p = self.params
        tls_params = None
        if p.tls:
            tls_params = aiomqtt.TLSParameters(
                ca_certs=p.ca_path, certfile=p.cert_path, keyfile=p.key_path
            )
        return aiomqtt.Client(
            p.host,
            p.port,
            username=p.username,
            password=p.password,
            identifier=self.client_id,
            clean_session=self._clean_session,
            will=self._will(),
            keepalive=p.keepalive_s,
            timeout=p.connect_timeout_s,
            tls_params=tls_params,
            tls_insecure=p.tls_insecure if p.tls else None,
            logger=logging.getLogger(f"{__name__}.paho"),
        )

    async def _run(self) -> None:
        delay_s = self.params.reconnect_min_s
        while not self._stop.is_set():
            established = False
            try:
                client = self._make_client()
                async with client:
                    established = True
                    await self._session(client)
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # any failure: log, back off, retry
                self.last_error = str(exc) or type(exc).__name__
                if established:
                    _LOG.warning("MQTT connection to %s lost: %s", self.params.url, exc)
                else:
                    self.connect_failures += 1
                    _LOG.info("MQTT connect to %s failed: %s", self.params.url, exc)
            finally:
                self._client = None
                self.connected.clear()
                self._disconnected.set()
                self._purge_qos0()
            if self._stop.is_set():
                break
            if established:
                delay_s = self.params.reconnect_min_s
            jitter = 1.0 + self.params.reconnect_jitter * self._rng.random()
            stop_wait = asyncio.ensure_future(self._stop.wait())
            sleep = asyncio.ensure_future(self._clock.sleep(delay_s * jitter))
            await asyncio.wait({stop_wait, sleep}, return_when=asyncio.FIRST_COMPLETED)
            stop_wait.cancel()
            sleep.cancel()
            delay_s = min(delay_s * self.params.reconnect_factor, self.params.reconnect_max_s)

    async def _session(self, client: aiomqtt.Client) -> None:
        """One connected session: re-subscribe, restore retained state, pump messages."""
        self._client = client
        self.connects += 1
        if self.connects > 1:
            self.reconnects += 1
        _LOG.info("MQTT connected to %s as %s", self.params.url, self.client_id)
        for topic_filter, qos in list(self._filters.items()):
            await client.subscribe(topic_filter, qos)
        queued_retained = {item.topic for item in self._outbox if item.retain}
        for topic, payload in list(self._last_retained.items()):
            if topic not in queued_retained:
                await client.publish(topic, payload, qos=1, retain=True)
        self.connected.set()
        self._disconnected.clear()
        tasks = [
            asyncio.ensure_future(self._receive(client)),
            asyncio.ensure_future(self._send(client)),
            asyncio.ensure_future(self._stop.wait()),
        ]
        try:
            done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
        for task in done:
            if not task.cancelled() and task.exception() is not None:
                raise task.exception()  # type: ignore[misc]

    async def _receive(self, client: aiomqtt.Client) -> None:
        async for message in client.messages:
            topic = message.topic.value
            raw = message.payload
            if isinstance(raw, bytes | bytearray):
                payload = bytes(raw)
            elif raw is None:
                payload = b""
            else:
                payload = str(raw).encode()
            self.received += 1
            for sub in list(self._subs):
                if topic_matches(sub.topic_filter, topic):
                    sub._deliver(topic, payload, min(message.qos, sub.qos))
        raise aiomqtt.MqttError("message stream ended")

    async def _send(self, client: aiomqtt.Client) -> None:
        while True:
            while not self._outbox:
                self._outbox_nonempty.clear()
                self._idle.set()
                await self._outbox_nonempty.wait()
            item = self._outbox[0]
            await client.publish(
                item.topic,
                item.payload,
                qos=item.qos,
                retain=item.retain,
                timeout=self.params.connect_timeout_s,
            )
            if self._outbox and self._outbox[0] is item:
                self._outbox.popleft()
            self.published += 1
            if item.retain:
                if item.payload:
                    self._last_retained[item.topic] = item.payload
                else:
                    self._last_retained.pop(item.topic, None)
            if not self._outbox:
                self._idle.set()
