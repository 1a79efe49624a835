"""python-can's `virtual` bus for one process, made cheaper in two ways.

- `QuickVirtualBus`: each receiver gets a cheap copy of a frame instead of a `copy.deepcopy`.
- `InlineVirtualBus`: an endpoint whose frames are handled in the thread that sends them,
  by a callback, instead of waiting in a queue for a thread of its own. The emulator uses
  it in the demo: on CPython, two threads exchanging eight frames a cycle cost four GIL and
  futex hand-offs a cycle, and each waits for the other thread to be scheduled, which on a
  VM is the tail of the cycle's execution time (BENCHMARKS.md, benchmark 5). Inline, the
  drives answer a SYNC before the daemon's `send` returns, as on a bus whose drives answer
  faster than the master reads.

Both are endpoints of python-can's own virtual channels: they share a channel with plain
`VirtualBus` endpoints and with each other.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable

import can
from can.interfaces.virtual import VirtualBus, channels_lock

FrameHandler = Callable[[can.Message], None]

# One lock per channel for every inline endpoint on it: a handler that sends a frame hands it
# to the other inline endpoints in the same thread, under the lock it already holds, so two
# endpoints' threads cannot each hold one lock and wait for the other's.
_channel_locks: dict[object, threading.RLock] = {}


def channel_lock(channel: object) -> threading.RLock:
    with channels_lock:
        return _channel_locks.setdefault(channel, threading.RLock())


class QuickVirtualBus(VirtualBus):
    """python-can's virtual bus, with a cheap copy of each frame for each receiver.

    `VirtualBus.send` gives every receiver a `copy.deepcopy` of the frame: ~20 µs here, of
    which the bytearray's generic deepcopy is most; a demo cycle sends eight frames between
    the daemon and the emulator, so that was a sixth of the cycle. The copy here is a new
    Message with a new bytearray: the same fields, the same isolation (the emulator reuses
    its frames), a fifth of the time.

    Its receive queue, when unbounded (python-can's default), is a `queue.SimpleQueue`: a put
    and a get of `queue.Queue` (Python, a Condition) took 4.8 µs here, of SimpleQueue (C)
    0.26 µs, and the daemon's endpoint takes every TPDO through it.
    """

    def __init__(self, channel: object = "channel-0", **kwargs) -> None:
        super().__init__(channel=channel, **kwargs)
        if kwargs.get("rx_queue_size", 0):
            return  # a bounded queue (it drops when full): keep python-can's
        fast: queue.SimpleQueue[can.Message] = queue.SimpleQueue()
        with channels_lock:
            i = next(i for i, q in enumerate(self.channel) if q is self.queue)
            old, self.channel[i], self.queue = self.queue, fast, fast
            # A frame sent into the old queue meanwhile is moved over, in order. (A sender that
            # took the old queue from the channel's list just before the swap and puts after
            # this loop would lose its frame: only while this endpoint is being opened.)
            while True:
                try:
                    fast.put(old.get_nowait())
                except queue.Empty:
                    break

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        all_sent = True
        for bus_queue in self.channel:
            if bus_queue is self.queue and not self.receive_own_messages:
                continue
            copied = can.Message(
                timestamp=timestamp,
                arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id,
                is_remote_frame=msg.is_remote_frame,
                is_error_frame=msg.is_error_frame,
                channel=self.channel_id,
                dlc=msg.dlc,
                data=bytearray(msg.data),
                is_fd=msg.is_fd,
                is_rx=bus_queue is not self.queue,
                bitrate_switch=msg.bitrate_switch,
                error_state_indicator=msg.error_state_indicator,
            )
            try:
                bus_queue.put(copied, block=True, timeout=timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")


class _Handoff:
    """Stands in the channel's list of receive queues for an inline endpoint.

    Senders call ``put`` as on a queue; with a handler attached the frame is handled there
    and then, under the channel's lock; without one it waits in the backlog (frames before
    `attach`, e.g. a master's NMT at boot, are not lost)."""

    def __init__(self, lock: threading.RLock):
        self.lock = lock
        self.handler: FrameHandler | None = None
        self.backlog: queue.Queue[can.Message] = queue.Queue()

    def put(self, msg: can.Message, block: bool = True, timeout: float | None = None) -> None:
        with self.lock:
            handler = self.handler
            if handler is None:
                self.backlog.put(msg)
            else:
                handler(msg)

    def get(self, block: bool = True, timeout: float | None = None) -> can.Message:
        return self.backlog.get(block, timeout)  # recv() before attach() or after detach()


class InlineVirtualBus(QuickVirtualBus):
    """A virtual-bus endpoint whose received frames go to a handler in the sender's thread.

    ``attach(handler)`` hands over the backlog and every frame from then on; the handler
    runs with `lock` held (the channel's), which the endpoint's owner also holds whenever it
    touches what the handler touches. ``detach()`` goes back to queueing (``recv`` works).
    A handler must not block: it runs inside another endpoint's ``send``.
    """

    def __init__(self, channel: object = "channel-0", **kwargs) -> None:
        super().__init__(channel=channel, **kwargs)
        self.lock = channel_lock(channel)
        self._handoff = _Handoff(self.lock)
        with channels_lock:
            i = next(i for i, q in enumerate(self.channel) if q is self.queue)
            self.channel[i] = self.queue = self._handoff  # send() and shutdown() look for it

    def attach(self, handler: FrameHandler) -> None:
        with self.lock:
            backlog = self._handoff.backlog
            while not backlog.empty():
                handler(backlog.get_nowait())
            self._handoff.handler = handler

    def detach(self) -> None:
        with self.lock:
            self._handoff.handler = None
