"""Live view: a Foxglove WebSocket client sees the cycles of a run, and the run never waits.

The client is a minimal RFC 6455 implementation over a socket (the `websockets` package is
not in the venv): enough of the protocol for the Foxglove WebSocket subprotocol.
"""

from __future__ import annotations

import base64
import json
import os
import socket
import struct
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("foxglove")

from dedc_hil import simulate  # noqa: E402
from dedc_hil.config import load_scenario, scenario_yaml  # noqa: E402
from dedc_hil.recorder.encoding import encode_cycle  # noqa: E402
from dedc_hil.recorder.live import LiveView, LiveViewError, parse_address  # noqa: E402
from dedc_hil.recorder.reader import read_log  # noqa: E402
from dedc_hil.recorder.schemas import CYCLE, ChannelSpec  # noqa: E402
from dedc_hil.recorder.sink import RecordSink  # noqa: E402
from dedc_hil.recorder.writer import McapLog  # noqa: E402
from tests.unit.helpers import SCENARIOS  # noqa: E402

# The issue asks for foxglove.websocket.v1; foxglove-sdk 0.30 renamed it and refuses the old
# name alone (400 "Missing expected sec-websocket-protocol header"), so the client offers both,
# the way the Foxglove app does, and the test records which one the server picked.
SUBPROTOCOLS = ("foxglove.websocket.v1", "foxglove.sdk.v1")
OP_MESSAGE_DATA = 0x01


class FoxgloveClient:
    """A WebSocket client (RFC 6455) speaking just enough foxglove.websocket.v1."""

    def __init__(
        self,
        host: str,
        port: int,
        timeout_s: float = 10.0,
        subprotocols: tuple[str, ...] = SUBPROTOCOLS,
    ) -> None:
        self.sock = socket.create_connection((host, port), timeout=timeout_s)
        key = base64.b64encode(os.urandom(16)).decode()
        request = (
            f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
            f"Sec-WebSocket-Version: 13\r\n"
            f"Sec-WebSocket-Protocol: {', '.join(subprotocols)}\r\n\r\n"
        )
        self.sock.sendall(request.encode())
        self._buf = b""
        head = self._read_until(b"\r\n\r\n").decode()
        status = head.split("\r\n", 1)[0]
        assert " 101 " in status, head
        headers = {
            k.strip().lower(): v.strip()
            for k, v in (line.split(":", 1) for line in head.split("\r\n")[1:] if ":" in line)
        }
        self.subprotocol = headers.get("sec-websocket-protocol")
        self.channels: dict[str, dict[str, Any]] = {}
        self.server_info: dict[str, Any] | None = None

    def _read_until(self, marker: bytes) -> bytes:
        while marker not in self._buf:
            self._recv_more()
        head, self._buf = self._buf.split(marker, 1)
        return head

    def _recv_more(self) -> None:
        data = self.sock.recv(1 << 16)
        if not data:
            raise ConnectionError("server closed the connection")
        self._buf += data

    def _read_exact(self, n: int) -> bytes:
        while len(self._buf) < n:
            self._recv_more()
        out, self._buf = self._buf[:n], self._buf[n:]
        return out

    def recv(self) -> tuple[int, bytes]:
        """One whole message: (opcode, payload); control frames are answered or skipped."""
        parts: list[bytes] = []
        first_opcode = None
        while True:
            b0, b1 = self._read_exact(2)
            fin, opcode = b0 & 0x80, b0 & 0x0F
            n = b1 & 0x7F
            if n == 126:
                (n,) = struct.unpack(">H", self._read_exact(2))
            elif n == 127:
                (n,) = struct.unpack(">Q", self._read_exact(8))
            mask = self._read_exact(4) if b1 & 0x80 else None
            payload = self._read_exact(n)
            if mask:
                payload = bytes(c ^ mask[i % 4] for i, c in enumerate(payload))
            if opcode == 0x9:  # ping
                self._send(0xA, payload)
                continue
            if opcode in (0xA,):
                continue
            if opcode == 0x8:
                raise ConnectionError("server sent close")
            if first_opcode is None:
                first_opcode = opcode
            parts.append(payload)
            if fin:
                return first_opcode, b"".join(parts)

    def _send(self, opcode: int, payload: bytes) -> None:
        mask = os.urandom(4)
        n = len(payload)
        if n < 126:
            head = struct.pack(">BB", 0x80 | opcode, 0x80 | n)
        elif n < 1 << 16:
            head = struct.pack(">BBH", 0x80 | opcode, 0x80 | 126, n)
        else:
            head = struct.pack(">BBQ", 0x80 | opcode, 0x80 | 127, n)
        masked = bytes(c ^ mask[i % 4] for i, c in enumerate(payload))
        self.sock.sendall(head + mask + masked)

    def send_json(self, obj: dict[str, Any]) -> None:
        self._send(0x1, json.dumps(obj).encode())

    def wait_for_channels(self, topics: set[str], timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not topics <= set(self.channels):
            assert time.monotonic() < deadline, f"no advertise for {topics - set(self.channels)}"
            opcode, payload = self.recv()
            if opcode != 0x1:
                continue
            msg = json.loads(payload)
            if msg.get("op") == "serverInfo":
                self.server_info = msg
            elif msg.get("op") == "advertise":
                for ch in msg["channels"]:
                    self.channels[ch["topic"]] = ch

    def subscribe(self, topic: str, subscription_id: int) -> None:
        channel_id = self.channels[topic]["id"]
        self.send_json(
            {"op": "subscribe", "subscriptions": [{"id": subscription_id, "channelId": channel_id}]}
        )

    def messages(self, until: Any, timeout_s: float = 20.0) -> list[tuple[int, int, bytes]]:
        """(subscription id, log time ns, payload) of data messages until `until(list)`."""
        out: list[tuple[int, int, bytes]] = []
        deadline = time.monotonic() + timeout_s
        while not until(out) and time.monotonic() < deadline:
            try:
                opcode, payload = self.recv()
            except (TimeoutError, ConnectionError):
                break  # the server closing (the run ended) ends the stream
            if opcode == 0x2 and payload[0] == OP_MESSAGE_DATA:
                sub_id, log_time = struct.unpack_from("<IQ", payload, 1)
                out.append((sub_id, log_time, payload[13:]))
        return out

    def close(self) -> None:
        try:
            self._send(0x8, struct.pack(">H", 1000))
        except OSError:
            pass
        self.sock.close()


# -- tests ------------------------------------------------------------------------------------


CYCLE_RECORD = {
    "seq": 0,
    "t": 0.0,
    **{name: [0.5, -0.25] for name in ("q", "dq", "q_ref", "dq_ref", "u_pd", "u_cons")},
    **{name: [0.5, -0.25] for name in ("u_outer", "d_hat", "u")},
    "saturated": [False, True],
}


def log_payloads(path: Path, topic: str) -> dict[int, tuple[int, bytes]]:
    """seq -> (log time, payload bytes) as mcap's own reader finds them in the log."""
    from mcap.reader import make_reader

    out = {}
    with open(path, "rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=[topic]):
            out[json.loads(message.data)["seq"]] = (message.log_time, message.data)
    return out


def metadata(path: Path) -> dict[str, str]:
    return {
        "version": "test",
        "config": scenario_yaml(path),
        "scenario": load_scenario(path).name,
        "mode": "simulate",
    }


def connect(live: LiveView, topics: set[str]) -> FoxgloveClient:
    client = FoxgloveClient("127.0.0.1", live.port)
    client.wait_for_channels(topics)
    return client


def test_parse_address() -> None:
    assert parse_address(None) == ("127.0.0.1", 8765)
    assert parse_address("9000") == ("127.0.0.1", 9000)
    assert parse_address("0.0.0.0:8766") == ("0.0.0.0", 8766)
    assert parse_address("localhost") == ("localhost", 8765)
    with pytest.raises(LiveViewError, match="port"):
        parse_address("host:http")
    with pytest.raises(LiveViewError, match="65535"):
        parse_address("70000")


@pytest.mark.parametrize("n_links", [3, 6, 12])
def test_a_simulate_run_streams_cycles_that_match_its_log(tmp_path: Path, n_links: int) -> None:
    from tests.unit.many_links import scenario_file

    scenario_path = (
        SCENARIOS / "fig9c_consensus_de.yaml" if n_links == 3 else scenario_file(tmp_path, n_links)
    )
    out = tmp_path / "live.mcap"
    with LiveView(port=0) as live:
        assert live.host == "127.0.0.1"  # loopback unless asked otherwise
        client = connect(live, {"/cycle", "/events", "/sim/truth"})
        assert client.subprotocol in SUBPROTOCOLS
        advertised = client.channels["/cycle"]
        assert advertised["schemaName"] == "dedc_hil.Cycle" and advertised["encoding"] == "json"
        assert json.loads(advertised["schema"]) == CYCLE.schema  # the log's own schema
        client.subscribe("/cycle", 7)
        assert live.wait_watched("/cycle", timeout_s=10)  # subscribed before the run starts

        def run() -> None:
            with McapLog(out, metadata(scenario_path)) as log:
                simulate.run(load_scenario(scenario_path), live.tee(log))

        runner = threading.Thread(target=run)
        runner.start()
        got = client.messages(lambda m: not runner.is_alive() and len(m) >= 200, timeout_s=15)
        runner.join()
        client.close()
    assert len(got) >= 200  # a fast offline run outpaces the view: most cycles are dropped
    expected = log_payloads(out, "/cycle")
    seqs = []
    for sub_id, log_time, payload in got:
        assert sub_id == 7
        seq = json.loads(payload)["seq"]
        assert (log_time, payload) == expected[seq]  # byte for byte the log's message
        seqs.append(seq)
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    # The decoded values agree with the reader's arrays too.
    cycles = read_log(out).cycles
    last = json.loads(got[-1][2])
    assert np.array_equal(np.array(last["u"]), cycles.u[last["seq"]])
    assert len(last["q"]) == len(last["saturated"]) == n_links == cycles.n_links


def test_puts_never_wait_and_drops_are_counted(monkeypatch: pytest.MonkeyPatch) -> None:
    import dedc_hil.recorder.sink as sink_mod

    real = sink_mod.encode_cycle

    def slow_encode(record: dict[str, Any]) -> bytes:
        time.sleep(0.005)  # a publisher far behind the loop
        return real(record)

    monkeypatch.setattr(sink_mod, "encode_cycle", slow_encode)
    record = CYCLE_RECORD
    with LiveView(port=0, queue_size=16) as live:
        client = connect(live, {"/cycle"})
        client.subscribe("/cycle", 1)
        assert live.wait_watched("/cycle", timeout_s=10)
        longest = 0.0
        started = time.perf_counter()
        for k in range(3000):
            t0 = time.perf_counter()
            assert live.write_cycle({**record, "seq": k}, k * 1_000_000)
            longest = max(longest, time.perf_counter() - t0)
        elapsed = time.perf_counter() - started
        got = client.messages(lambda m: len(m) >= 5, timeout_s=5)
        client.close()
        dropped = live.dropped
    assert elapsed < 1.0  # 3000 puts; the publisher alone would need 15 s
    assert longest < 0.005  # not one put waited for the publisher
    assert dropped > 2000 and got


def test_tee_forwards_and_passes_the_rest_through() -> None:
    class Recorder(RecordSink):
        """Takes events, drops cycles, and remembers the payloads."""

        dropped = 3

        def __init__(self) -> None:
            self.calls: list[tuple[str, bytes]] = []

        def _offer(self, spec: ChannelSpec, encode: Any, args: tuple, log_time_ns: int) -> bool:
            self.calls.append((spec.topic, encode(*args)))
            return spec.topic == "/events"

    recorder = Recorder()
    live = LiveView(port=0)  # not started: offers are refused, nothing blocks
    tee = live.tee(recorder)
    record = CYCLE_RECORD
    assert tee.write_cycle(record, 0) is False and tee.write_event(2, "hello", 0) is True
    assert tee.write_can(0.0, 0x181, b"\x01", 0) is False  # the view does not serve /can
    assert [topic for topic, _ in recorder.calls] == ["/cycle", "/events", "/can"]
    assert recorder.calls[0][1] == encode_cycle(record)  # the recorder's own bytes
    assert json.loads(recorder.calls[1][1])["message"] == "hello"
    assert tee.dropped == 3 and live.dropped == 0  # attributes are the recorder's


def test_a_busy_port_is_one_clear_error() -> None:
    with LiveView(port=0) as first:
        with pytest.raises(LiveViewError, match="cannot serve"):
            LiveView(port=first.port).start()
