"""The cycle's frames compiled per configuration: the bus side of the control core's method
(`control.folded`).

`CyclicIO` knows its drives, their profiles and the objects each PDO maps once, at start; what
is left to do per frame is a handful of stores. The generic code paid for that generality on
every frame (a dict per TPDO, a loop of `setattr` over the kept objects, a loop over the
tracks at every SYNC and at the end of every collect, a list per RPDO). Here it is written
out once for this configuration as straight-line Python, every drive unrolled, every
COB-ID, size and bit a literal, and compiled:

    tpdo_<cob>(data, timestamp)   one TPDO taken: its values held, the drive's freshness;
                                  True when it was the last drive the cycle waited for
    start_cycle(sync_time_ns)     a SYNC opens the cycle
    sync()                        ... and the SYNC goes out; whether it did
    begin_collect()               the collect of every drive starts (outstanding counted)
    end_collect()                 the cycle's Sample, missed TPDOs counted
    collect(deadline, wait_for)   the three for every drive: begin, the frames (FieldBus.pump)
                                  until all are in or the deadline, end; a subset of the
                                  drives (wait_for) goes through CyclicIO's three steps
    command(words, torques)       every RPDO packed and sent; the count sent

The state stays in `CyclicIO` and its `DriveTrack`s, which the watch and the status read as
before. The rules (what is stale, a duplicate, fresh, held) are `CyclicIO`'s docstring's;
`tests/unit/test_frameplan.py` holds them to the letter, frame by frame.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from dedc_hil.fieldbus import cia402
from dedc_hil.fieldbus.bus import SYNC_FRAME, FrameHandler
from dedc_hil.fieldbus.pdo import Codec

if TYPE_CHECKING:
    from dedc_hil.runtime.cycle import CyclicIO, Sample


def _compile(source: str, namespace: dict[str, Any]) -> dict[str, Any]:
    exec(compile(source, "<frame plan>", "exec"), namespace)  # noqa: S102
    return namespace


def _tpdo_source(name: str, j: int, bit: int, all_bits: int, codec: Codec, kept) -> list[str]:
    """One TPDO's handler: ``kept`` = ((value's place in the frame, the track's field), ...)."""
    t = f"t{j}"
    if [i for i, _ in kept] == list(range(len(codec.keys))):  # every value kept, in order
        store = [f"    {', '.join(f'{t}.{f}' for _, f in kept)}, = unpack_{name}(data)"]
    else:
        store = [f"    v = unpack_{name}(data)"] + [f"    {t}.{f} = v[{i}]" for i, f in kept]
    return [
        f"def tpdo_{name}(data, timestamp):",
        f"    if len(data) != {codec.size}:",
        f"        io._bad_tpdo({j}, codec_{name}, data)",
        "        return False",
        # Late for its cycle, but newer than what is held: hold this one instead, so a drive
        # that lags keeps the controller a period behind rather than blind.
        *store,
        "    if not io._in_cycle:",
        f"        {t}.stale_tpdo += 1",
        "        return False",
        *(_fresh_one(t) if all_bits == 1 else _fresh_of_all(t, bit, all_bits)),
        f"    if io._want[{j}]:",
        "        io._outstanding -= 1",
        "        return io._outstanding <= 0",
        "    return False",
    ]


def _fresh_one(t: str) -> list[str]:
    """The drive's only TPDO: fresh with it (got and fresh are set and reset together)."""
    return [
        f"    if {t}.got:",
        f"        {t}.duplicates += 1",
        "        return False",
        f"    {t}.got = 1",
        f"    {t}.fresh = True",
    ]


def _fresh_of_all(t: str, bit: int, all_bits: int) -> list[str]:
    """One of several TPDOs: fresh once every one of them is in."""
    return [
        f"    got = {t}.got",
        f"    if got & {bit}:",
        f"        {t}.duplicates += 1",
        f"    got |= {bit}",
        f"    {t}.got = got",
        f"    if got != {all_bits} or {t}.fresh:",
        "        return False",
        f"    {t}.fresh = True",
    ]


@dataclass(frozen=True)
class FramePlan:
    tpdo: dict[int, FrameHandler]  # COB-ID -> its handler, for FieldBus.pump
    start_cycle: Callable[..., None]
    sync: Callable[[], bool]
    begin_collect: Callable[[], None]
    end_collect: Callable[[], Sample]
    collect: Callable[..., Sample]
    command: Callable[..., int]


def compile_plan(io: CyclicIO, sample: type[Sample]) -> FramePlan:
    """The functions above for ``io``'s drives and profiles (its `_tpdo` and `_rpdo` maps);
    ``sample``: the class end_collect builds (cycle.Sample, which imports this module)."""
    n = len(io.tracks)
    ts = [f"t{j}" for j in range(n)]
    namespace: dict[str, Any] = {"io": io, "_new": tuple.__new__}
    namespace["ndarray"] = np.ndarray
    namespace["struct_error"] = struct.error
    namespace.update({t: track for t, track in zip(ts, io.tracks, strict=True)})
    namespace["Sample"] = sample
    lines: list[str] = []
    handlers = {}
    for cob, (j, bit, codec, kept) in io._tpdo.items():
        name = f"{cob:03x}"
        namespace[f"codec_{name}"] = codec
        namespace[f"unpack_{name}"] = codec.struct.unpack
        lines += _tpdo_source(name, j, bit, io.tracks[j].all_tpdos, codec, kept)
        handlers[cob] = f"tpdo_{name}"

    lines.append("def start_cycle(sync_time_ns=None):")
    lines += _start_lines(ts, "sync_time_ns")
    namespace["SYNC_ID"], namespace["SYNC"] = cia402.SYNC_ID, SYNC_FRAME
    lines.append("def sync():")
    lines += _start_lines(ts, "None")
    lines += [
        "    if io.bus.send_data(SYNC_ID, b'', SYNC):",
        "        io.syncs_sent += 1",
        "        return True",
        "    return False",
    ]

    outstanding = " + ".join(f"(not {t}.fresh)" for t in ts)
    lines += ["def begin_collect():", f"    io._outstanding = {outstanding}"]
    lines.append("def end_collect():")
    lines += _end_lines(io, ts)
    lines += [
        "def collect(deadline_s, wait_for=None):",
        "    if wait_for is not None:",
        "        return io._collect_some(deadline_s, wait_for)",
        "    io._want = io._all",
        f"    io._n_want = {n}",
        f"    io._outstanding = outstanding = {outstanding}",
        "    if outstanding > 0:",
        "        io.bus.pump(io._handlers, deadline_s)",
        *_end_lines(io, ts),
    ]

    # RPDOs: each codec's values picked from its drive's (controlword, torque) (RX_KNOWN)
    lines += [
        "def command(words, torques):",
        "    if type(torques) is ndarray:",
        "        torques = torques.tolist()",
        "    try:",
        f"        {', '.join(f'w{j}' for j in range(n))}, = words",
        f"        {', '.join(f'q{j}' for j in range(n))}, = torques",
        "    except ValueError:",
        "        return io._command_checked(words, torques)",
        "    try:",
    ]
    terms = []
    for j, rpdos in enumerate(io._rpdo):
        values = (f"w{j}", f"q{j}")
        for k, (codec, picks) in enumerate(rpdos):
            name = f"{codec.cob_id:03x}_{k}"
            namespace[f"pack_{name}"] = codec.struct.pack
            args = ", ".join(values[i] for i in picks)
            lines.append(f"        d_{name} = pack_{name}({args})")
            terms.append(f"send({codec.cob_id}, d_{name})")
    lines += [
        "    except struct_error:",  # out of range, or not an int: the checked path says which
        "        return io._command_checked(words, torques)",
        "    send = io.bus.send_data",
        f"    return {' + '.join(terms) if terms else '0'}",
    ]
    ns = _compile("\n".join(lines) + "\n", namespace)
    return FramePlan(
        tpdo={cob: ns[fn] for cob, fn in handlers.items()},
        start_cycle=ns["start_cycle"],
        sync=ns["sync"],
        begin_collect=ns["begin_collect"],
        end_collect=ns["end_collect"],
        collect=ns["collect"],
        command=ns["command"],
    )


def _start_lines(ts: list[str], sync_time: str) -> list[str]:
    """A SYNC opens the cycle: no drive fresh, every wanted one outstanding."""
    lines = []
    for t in ts:
        lines += [f"    {t}.fresh = False", f"    {t}.got = 0"]
    return lines + [
        "    io._in_cycle = True",
        "    io._outstanding = io._n_want",
        f"    io.sync_time_ns = {sync_time}",
    ]


def _end_lines(io: CyclicIO, ts: list[str]) -> list[str]:
    """The collect ends: missed TPDOs counted, the cycle's Sample returned."""
    n = len(ts)
    fresh = [f"f{j}" for j in range(n)]
    lines = ["    io._in_cycle = False"]
    for t, f in zip(ts, fresh, strict=True):
        lines += [
            f"    {f} = {t}.fresh",
            f"    if {f}:",
            f"        {t}.missed_run = 0",
            "    else:",
            f"        {t}.missed_run += 1",
            f"        {t}.missed_total += 1",
        ]
    held = ", ".join(f"c{j}" for j in range(n))
    lines += [f"    c{j} = {t}.counts" for j, t in enumerate(ts)]
    lines += [
        f"    if {' or '.join(f'c{j} is None' for j in range(n))}:",
        "        counts = None",
        "    else:",
        f"        counts = ({held},)",
    ]
    if io.velocity_measured:
        lines.append(f"    velocity = ({', '.join(f'{t}.velocity' for t in ts)},)")
    else:
        lines.append("    velocity = None")
    return lines + [
        "    return _new(Sample, (("
        + ", ".join(f"{t}.statusword" for t in ts)
        + ",), counts, ("
        + ", ".join(f"{t}.torque" for t in ts)
        + f",), ({', '.join(fresh)},), velocity))"
    ]
