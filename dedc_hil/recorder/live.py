"""Live view: the cycle topics over the Foxglove WebSocket protocol while a run goes on.

`LiveView` starts a foxglove-sdk WebSocket server (127.0.0.1 by default) with the log's own
topics and JSON Schemas (/cycle, /sim/truth, /events), so Foxglove shows a run as it happens
with the same panels and field names as its MCAP log.

It is a `sink.RecordSink` that never slows the control thread. `write_cycle` and friends
do one `deque.append` (no lock, no encoding, no syscall): the deque is bounded, so when the
publisher thread falls behind the oldest records fall out, counted in `dropped`; nothing
ever waits. The publisher thread encodes (the recorder's encoder: same bytes as the log)
and hands messages to foxglove's server, which queues per client and drops the oldest for
a slow client. It publishes one message per GIL hold (`time.sleep(0)` between), so the
control thread waking from its sleep never waits behind a burst, and it skips encoding
while no client is subscribed.

Use it as a context manager, and `tee(sink)` to feed it from the same calls that feed a
`ThreadedRecorder` or an `McapLog`; see docs/NOTES-live.md. /can is not served (`write_can`
returns False).
"""

from __future__ import annotations

import itertools
import threading
import time
from collections import deque
from typing import Any

from dedc_hil.recorder import schemas
from dedc_hil.recorder.schemas import CYCLE, EVENTS, TRUTH, ChannelSpec
from dedc_hil.recorder.sink import Encoder, RecordSink, Tee
from dedc_hil.threads import helper_thread

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
DEFAULT_QUEUE = 4096  # records; ~4 s at 1 kHz before the oldest fall out
POLL_S = 0.005  # publisher sleep when idle: latency to Foxglove, not load on the loop
LIVE_TOPICS = (CYCLE, TRUTH, EVENTS)
_SERVED = frozenset(spec.topic for spec in LIVE_TOPICS)


class LiveViewError(ValueError):
    """A bad --live address or a port the server cannot bind; one line, for the CLI."""


def parse_address(text: str | None) -> tuple[str, int]:
    """'HOST:PORT', 'PORT' or 'HOST' (defaults 127.0.0.1 and 8765) for a --live option."""
    if not text:
        return DEFAULT_HOST, DEFAULT_PORT
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = (DEFAULT_HOST, text) if text.isdigit() else (text, str(DEFAULT_PORT))
    try:
        number = int(port)
    except ValueError:
        raise LiveViewError(f"--live: port must be a number, got {port!r}") from None
    if not 0 <= number <= 65535:
        raise LiveViewError(f"--live: port must be 0..65535, got {number}")
    return host or DEFAULT_HOST, number


class LiveView(RecordSink):
    """A Foxglove WebSocket server fed without blocking; see the module docstring."""

    def __init__(
        self,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        *,
        name: str = "dedc-hil",
        queue_size: int = DEFAULT_QUEUE,
        max_rate_hz: float | None = None,
    ) -> None:
        if queue_size < 1:
            raise ValueError("queue_size must be >= 1")
        self.host = host
        self.requested_port = port
        self.name = name
        self.max_rate_hz = max_rate_hz
        self._min_gap_ns = 0 if not max_rate_hz else round(1e9 / max_rate_hz)
        self._last_cycle_ns: int | None = None
        self._queue: deque[tuple[ChannelSpec, Encoder, tuple, int]] = deque(maxlen=queue_size)
        self._offered = itertools.count()  # next() is atomic: several threads may put
        self._offered_n = 0
        self.published = 0
        self.unwatched = 0  # records dropped because no client subscribed to the topic
        self._stop = threading.Event()
        # Set by the server when a client subscribes to the topic (cleared when none is left).
        self._watched = {spec.topic: threading.Event() for spec in LIVE_TOPICS}
        self._thread: threading.Thread | None = None
        self._server: Any = None
        self._channels: dict[str, Any] = {}
        self._context: Any = None
        self.failed: BaseException | None = None

    # -- lifecycle --

    def start(self) -> LiveView:
        try:
            import foxglove
        except ImportError:
            raise LiveViewError(
                "--live needs the foxglove-sdk package (pip install 'dedc-hil[live]')"
            ) from None
        # A private context, so several views (tests) never share channels. It must live as
        # long as the server: once the Python object is collected, channels stop advertising.
        self._context = context = foxglove.Context()
        for spec in LIVE_TOPICS:
            schema = foxglove.Schema(
                name=spec.schema_name, encoding=schemas.SCHEMA_ENCODING, data=spec.schema_bytes
            )
            self._channels[spec.topic] = foxglove.Channel(
                spec.topic,
                schema=schema,
                message_encoding=schemas.MESSAGE_ENCODING,
                context=context,
            )
        try:
            self._server = foxglove.start_server(
                name=self.name,
                host=self.host,
                port=self.requested_port,
                context=context,
                server_listener=_subscription_listener(self._watched, self._channels),
            )
        except Exception as exc:  # the SDK raises its own error types for a busy port
            raise LiveViewError(
                f"--live: cannot serve on {self.host}:{self.requested_port}: {exc}"
            ) from None
        self._thread = helper_thread(self._run, "dedc-hil-live")
        self._thread.start()
        return self

    def wait_watched(self, topic: str, timeout_s: float) -> bool:
        """Wait until a client is subscribed to `topic`; False if none is after `timeout_s`."""
        return self._watched[topic].wait(timeout_s)

    @property
    def port(self) -> int:
        return self._server.port if self._server is not None else self.requested_port

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def stop(self, timeout_s: float = 2.0) -> None:
        """Publish what is queued (briefly), then stop the thread and the server."""
        if self._thread is not None:
            deadline = time.monotonic() + timeout_s
            while self._queue and time.monotonic() < deadline and self.failed is None:
                time.sleep(POLL_S)
            self._stop.set()
            self._thread.join(timeout_s)
            self._thread = None
        if self._server is not None:
            self._server.stop()
            self._server = None
        for channel in self._channels.values():
            channel.close()
        self._channels.clear()
        self._context = None

    def __enter__(self) -> LiveView:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    @property
    def dropped(self) -> int:
        """Records that fell out of the full queue (the publisher was behind)."""
        offered = self._offered_n
        return max(0, offered - self.published - self.unwatched - len(self._queue))

    # -- the producer side: never blocks --

    def _offer(self, spec: ChannelSpec, encode: Encoder, args: tuple, log_time_ns: int) -> bool:
        if spec.topic not in _SERVED:
            return False  # /can
        if spec is CYCLE and self._min_gap_ns:
            last = self._last_cycle_ns
            if last is not None and 0 <= log_time_ns - last < self._min_gap_ns:
                return False
            self._last_cycle_ns = log_time_ns
        if self._thread is None:
            return False
        self._offered_n = next(self._offered) + 1
        self._queue.append((spec, encode, args, int(log_time_ns)))
        return True

    def tee(self, sink: RecordSink) -> Tee:
        """A sink that feeds `sink` and then this view from the same calls."""
        return Tee(sink, self)

    # -- the publisher thread --

    def _run(self) -> None:
        queue, channels = self._queue, self._channels
        while not self._stop.is_set():
            try:
                spec, encode, args, log_time_ns = queue.popleft()
            except IndexError:
                self._stop.wait(POLL_S)
                continue
            channel = channels[spec.topic]
            try:
                if not channel.has_sinks():
                    self.unwatched += 1
                    continue
                channel.log(encode(*args), log_time=log_time_ns)
            except Exception as exc:  # a bad record must not end the view; count it
                self.failed = exc
                self.unwatched += 1
                continue
            self.published += 1
            time.sleep(0)  # hand the GIL back after every message


def _subscription_listener(watched: dict[str, threading.Event], channels: dict[str, Any]) -> Any:
    """A foxglove ServerListener that keeps `watched` (topic -> Event) up to date."""
    from foxglove.websocket import ServerListener

    class Subscriptions(ServerListener):
        def on_subscribe(self, client: Any, channel: Any) -> None:
            if channel.topic in watched:
                watched[channel.topic].set()

        def on_unsubscribe(self, client: Any, channel: Any) -> None:
            ours = channels.get(channel.topic)
            if channel.topic in watched and (ours is None or not ours.has_sinks()):
                watched[channel.topic].clear()

    return Subscriptions()
