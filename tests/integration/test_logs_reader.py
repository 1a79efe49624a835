"""Logs written by dedc-hil read back exactly, by this package and by mcap's own reader.

- round trip: a simulate run kept in memory equals what the reader gives back, bit for bit;
- the JSON Schema in each log (read from the log's Schema records, not from this package)
  validates every message;
- mcap's `make_reader` (its own JSON decoder factory, summary, chunk and message indexes)
  accounts for every channel, schema and message, with the same values;
- the fast numeric decoder agrees with plain json.loads on random and awkward records, any
  number of links and optional fields in some messages only, and falls back for payloads a
  different writer made;
- rotated sets read as one log.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any
from unittest import mock

import jsonschema
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.decoder import DecoderFactory
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader

from dedc_hil import simulate
from dedc_hil.config import load_scenario, scenario_yaml
from dedc_hil.recorder import json_columns, mcap_walk, reader, schemas
from dedc_hil.recorder.reader import Cycles, iter_cycles, read_log
from dedc_hil.recorder.writer import McapLog
from tests.unit.helpers import SCENARIOS

SCENARIO = SCENARIOS / "fig9c_consensus_de.yaml"


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


def metadata_for(path: Path, mode: str = "simulate") -> dict[str, str]:
    scenario = load_scenario(path)
    return {
        "version": "test",
        "config": scenario_yaml(path),
        "scenario": scenario.name,
        "mode": mode,
    }


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, simulate.Trace]:
    """fig9c written by the recorder, and the same run's arrays kept in memory."""
    out = tmp_path_factory.mktemp("sim") / "fig9c.mcap"
    with McapLog(out, metadata_for(SCENARIO)) as log:
        trace = simulate.run(load_scenario(SCENARIO), log, keep_trace=True)
    assert trace is not None
    return out, trace


class JsonDecoderFactory(DecoderFactory):
    """mcap's decoder hook with a plain JSON decoder: nothing of dedc_hil involved."""

    def decoder_for(self, message_encoding: str, schema: Any) -> Any:
        if message_encoding == "json" and schema is not None and schema.encoding == "jsonschema":
            return lambda data: json.loads(data)
        return None


# -- round trip and schemas -------------------------------------------------------------------


def test_simulate_log_reads_back_bit_identical(simulated) -> None:
    path, trace = simulated
    data = read_log(path)
    assert not data.truncated and data.recovered_cycles == len(trace.t) == 5000
    for name, expected in trace.cycle.items():
        got = getattr(data.cycles, name)
        if expected.dtype == np.bool_:
            assert np.array_equal(got, expected), name
        else:
            assert np.array_equal(bits(got), bits(expected)), name
    for name, expected in trace.truth.items():
        assert np.array_equal(bits(getattr(data.truth, name)), bits(expected)), name
    assert np.array_equal(data.cycles.seq, np.arange(5000))
    assert np.array_equal(data.cycles.log_time_ns, np.arange(5000) * 1_000_000)


def test_schema_records_in_the_log_validate_every_message(simulated) -> None:
    path, _ = simulated
    with open(path, "rb") as f:
        mcap_reader = make_reader(f)
        summary = mcap_reader.get_summary()
        validators = {}
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == "jsonschema"
            document = json.loads(schema.data)
            jsonschema.Draft202012Validator.check_schema(document)
            validators[channel.id] = jsonschema.Draft202012Validator(document)
        counts: dict[str, int] = {}
        for _, channel, message in mcap_reader.iter_messages():
            validators[channel.id].validate(json.loads(message.data))
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    # /events: the run, where the reference started, done
    assert counts == {"/cycle": 5000, "/sim/truth": 5000, "/events": 3}
    # And a message that breaks the contract is caught by the same schema.
    cycle_channel = next(c for c in summary.channels.values() if c.topic == "/cycle")
    with pytest.raises(jsonschema.ValidationError):
        validators[cycle_channel.id].validate({"seq": -1, "t": 0.0})


def test_mcap_make_reader_accounts_for_every_channel_schema_and_message(simulated) -> None:
    path, _ = simulated
    ours = reader.LogScan(path)
    data_parts = list(ours.parts())
    assert data_parts
    with open(path, "rb") as f:
        mcap_reader = make_reader(f, validate_crcs=True, decoder_factories=[JsonDecoderFactory()])
        summary = mcap_reader.get_summary()
        assert summary is not None and summary.statistics is not None
        stats = summary.statistics
        topics = {c.id: c.topic for c in summary.channels.values()}
        # Every channel and schema of the contract, once each, with its schema name.
        assert sorted(topics.values()) == sorted(spec.topic for spec in schemas.CHANNELS)
        assert stats.channel_count == len(schemas.CHANNELS) == len(summary.schemas)
        assert stats.schema_count == len(summary.schemas)
        names = {topics[c.id]: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert names == {spec.topic: spec.schema_name for spec in schemas.CHANNELS}
        # Message counts: statistics, the chunk indexes' message indexes, and a full pass.
        by_topic = {topics[cid]: n for cid, n in stats.channel_message_counts.items()}
        assert stats.message_count == sum(by_topic.values())
        assert by_topic == {t: n for t, n in ours.topic_counts().items() if n}
        assert len(summary.chunk_indexes) == ours.files[0].chunks
        indexed = {}
        for chunk in summary.chunk_indexes:
            for cid in chunk.message_index_offsets:
                indexed[topics[cid]] = indexed.get(topics[cid], 0) + 1
        assert set(indexed) == {t for t, n in by_topic.items() if n}
        decoded: dict[str, list[Any]] = {}
        for _, channel, message, obj in mcap_reader.iter_decoded_messages():
            decoded.setdefault(channel.topic, []).append((message.log_time, obj))
        assert {t: len(v) for t, v in decoded.items()} == {t: n for t, n in by_topic.items() if n}
        assert [m.name for m in mcap_reader.iter_metadata()] == [schemas.METADATA_NAME]
    # The same values through mcap's decoder as through ours.
    cycles = Cycles.concatenate([p for t, p in data_parts if t == "/cycle"])
    objs = [obj for _, obj in decoded["/cycle"]]
    assert [t for t, _ in decoded["/cycle"]] == cycles.log_time_ns.tolist()
    for name in schemas.CYCLE_LINK_FLOAT_FIELDS:
        assert np.array_equal(bits(np.array([o[name] for o in objs])), bits(getattr(cycles, name)))
    # And mcap's non-indexed stream reader sees the same records.
    with open(path, "rb") as f:
        records = StreamReader(f, validate_crcs=True).records
        streamed = sum(1 for r in records if isinstance(r, Message))
    assert streamed == stats.message_count


# -- the fast decoder against json.loads ------------------------------------------------------

AWKWARD = [
    0.1 + 0.2,
    1e-300,
    -0.0,
    5e-324,
    -2.2250738585072014e-308,
    1.7976931348623157e308,
    1e16,
    -1e-05,
    123456789.0,
    1.0 / 3.0,
    math.pi,
    0.0,
    -1.5e-7,
]
floats = st.one_of(
    st.sampled_from(AWKWARD),
    st.floats(allow_nan=False, allow_infinity=False),
    st.integers(-(10**6), 10**6).map(float),
)


@st.composite
def cycle_batches(draw: Any) -> tuple[int, list[dict[str, Any]]]:
    n_links = draw(st.integers(1, 6))
    n = draw(st.integers(1, 60))
    realtime = draw(st.sampled_from(["never", "always", "some"]))
    records = []
    for k in range(n):
        rec: dict[str, Any] = {"seq": k + draw(st.integers(0, 2**40)), "t": draw(floats)}
        for name in schemas.CYCLE_LINK_FLOAT_FIELDS:
            rec[name] = draw(st.lists(floats, min_size=n_links, max_size=n_links))
        rec["saturated"] = draw(st.lists(st.booleans(), min_size=n_links, max_size=n_links))
        if realtime == "always" or (realtime == "some" and draw(st.booleans())):
            rec["late_us"] = draw(floats)
            rec["exec_us"] = draw(floats)
        if draw(st.integers(0, 4)) == 0:
            rec["missed"] = draw(st.lists(st.booleans(), min_size=n_links, max_size=n_links))
        records.append(rec)
    return n_links, records


def _expected(records: list[dict[str, Any]], name: str, fill: Any, dtype: Any) -> np.ndarray:
    return np.array([r.get(name, fill) for r in records], dtype=dtype)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cycle_batches())
def test_fast_decoder_equals_json_loads(batch: tuple[int, list[dict[str, Any]]]) -> None:
    n_links, records = batch
    from dedc_hil.recorder.encoding import encode_cycle

    payloads = [encode_cycle(r) for r in records]
    # The writer's payloads always take the fast path: the json fallback must not run.
    with mock.patch.object(json_columns, "decode_list", side_effect=AssertionError("fallback")):
        got = Cycles.from_payloads(payloads, list(range(len(records))))
    reference = Cycles.from_messages([json.loads(p) for p in payloads], list(range(len(records))))
    for f in dataclasses.fields(Cycles):
        a, b = getattr(got, f.name), getattr(reference, f.name)
        assert (a is None) == (b is None), f.name
        if a is None:
            continue
        assert a.dtype == b.dtype and a.shape == b.shape, f.name
        if a.dtype == np.float64:
            assert np.array_equal(bits(a), bits(b)), f.name  # NaN fills have one bit pattern
        else:
            assert np.array_equal(a, b), f.name
    # The plain reference itself matches the records.
    assert np.array_equal(bits(got.t), bits(_expected(records, "t", None, np.float64)))
    assert np.array_equal(got.seq, _expected(records, "seq", None, np.int64))


def test_fast_decoder_falls_back_for_other_writers() -> None:
    # Another key order with spaces, an unsigned and an uppercase exponent, integers where
    # floats are expected: none of it may be mis-read; all of it decodes as json.loads does.
    base = {name: [0.25, -0.5] for name in schemas.CYCLE_LINK_FLOAT_FIELDS}
    compact = json.dumps(base, separators=(",", ":"))[1:-1].encode()
    variants = [
        json.dumps({"t": 0.5, "seq": 3, **base, "saturated": [True, False]}).encode(),
        b'{"seq":1,"t":1e5,' + compact + b',"saturated":[false,true]}',
        b'{"seq":2,"t":2E5,' + compact + b',"saturated":[true,true]}',
        b'{"seq":4,"t":7,' + compact.replace(b"0.25", b"1") + b',"saturated":[false,false]}',
    ]
    times = list(range(len(variants)))
    c = Cycles.from_payloads(variants, times)
    expected = Cycles.from_messages([json.loads(v) for v in variants], times)
    for f in dataclasses.fields(Cycles):
        a, b = getattr(c, f.name), getattr(expected, f.name)
        assert (a is None and b is None) or np.array_equal(a, b), f.name
    assert c.t.tolist() == [0.5, 1e5, 2e5, 7.0] and c.seq.tolist() == [3, 1, 2, 4]
    assert c.q[3].tolist() == [1.0, -0.5]
    # Each alone takes the fast path or falls back, and is right either way.
    for k, v in enumerate(variants):
        one = Cycles.from_payloads([v], [k])
        assert one.t[0] == expected.t[k] and one.seq[0] == expected.seq[k]


def test_fields_selection_decodes_only_what_is_asked(simulated) -> None:
    path, trace = simulated
    parts = list(iter_cycles(path, batch=1000, fields=("seq", "u", "saturated")))
    assert [len(p) for p in parts] == [1000] * 5
    c = Cycles.concatenate(parts)
    assert c.q is None and c.d_hat is None and c.late_us is None
    assert np.array_equal(bits(c.u), bits(trace.cycle["u"]))
    with pytest.raises(ValueError, match="unknown"):
        list(iter_cycles(path, fields=("nope",)))


# -- rotated sets -----------------------------------------------------------------------------


def test_rotated_simulate_log_reads_as_one(tmp_path: Path, simulated) -> None:
    _, trace = simulated
    with McapLog(
        tmp_path / "rot.mcap", metadata_for(SCENARIO), chunk_size=64 * 1024, rotate_bytes=300_000
    ) as log:
        simulate.run(load_scenario(SCENARIO), log)
    assert len(log.paths) >= 4
    data = read_log(tmp_path / "rot.mcap")  # the stem the set was named after
    assert len(data.files) == len(log.paths) and not data.truncated
    assert np.array_equal(bits(data.cycles.u), bits(trace.cycle["u"]))
    assert np.array_equal(data.cycles.seq, np.arange(5000))
    total = 0
    for p in log.paths:  # every file stands alone for another MCAP reader
        with open(p, "rb") as f:
            summary = make_reader(f).get_summary()
        cycle_id = next(c.id for c in summary.channels.values() if c.topic == "/cycle")
        total += summary.statistics.channel_message_counts.get(cycle_id, 0)
    assert total == 5000


def test_chunks_are_found_by_their_message_indexes_and_checked(simulated, tmp_path: Path):
    path, trace = simulated
    walks = []
    real_walk = mcap_walk.FileWalk._walk_chunk

    def counting_walk(self, data):
        walks.append(len(data))
        return real_walk(self, data)

    with mock.patch.object(mcap_walk.FileWalk, "_walk_chunk", counting_walk):
        data = read_log(path)
    # Only the first chunk is walked: it holds the Schema and Channel records.
    assert len(walks) == 1 and data.files[0].chunks > 5
    assert np.array_equal(bits(data.cycles.u), bits(trace.cycle["u"]))

    # An index that lies (one offset moved) is not trusted: that chunk is walked instead.
    blob = bytearray(path.read_bytes())
    with open(path, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[2]
    offsets = dict(chunk.message_index_offsets)
    first_entry = min(offsets.values()) + 9 + 6 + 8 + 8  # header, channel+len, time, offset
    blob[first_entry - 8] ^= 0x01
    forged = tmp_path / "forged.mcap"
    forged.write_bytes(bytes(blob))
    walks.clear()
    with mock.patch.object(mcap_walk.FileWalk, "_walk_chunk", counting_walk):
        data = read_log(forged)
    assert len(walks) == 2 and not data.truncated
    assert np.array_equal(bits(data.cycles.u), bits(trace.cycle["u"]))
    assert np.array_equal(bits(data.truth.q), bits(trace.truth["q"]))
