"""DriveWatch.check: its steady-state shortcut says nothing where the full checks would say
something (every combination of freshness, statusword and heartbeat age, against
supervision.check_drives on DriveStatus built here by hand)."""

from __future__ import annotations

import itertools

import pytest

from dedc_hil.control import supervision
from dedc_hil.fieldbus import cia402
from dedc_hil.runtime.cycle import DriveTrack
from dedc_hil.runtime.demo import demo_config
from dedc_hil.runtime.watch import DriveWatch, Fault

ENABLED = 0x0237  # operation enabled, voltage enabled, remote
ENABLED_WARNING = 0x02B7  # the same with the warning bit (0x80): still enabled
SWITCHED_ON = 0x0233  # not enabled
FAULT = 0x0218
TIMEOUT_MS = 1000
NOW_S = 100.0


class FakeIO:
    def __init__(self, tracks):
        self.tracks = tracks

    def take_events(self):
        return []


class FakeRecording:
    def __init__(self):
        self.warnings = []

    def warn(self, msg):
        self.warnings.append(msg)

    def event(self, level, msg):
        pass


def watch_of(tracks) -> DriveWatch:
    cfg = demo_config("lockstep", "virtual", "test")
    assert cfg.drives.heartbeat_ms and cfg.drives.heartbeat_timeout_ms == TIMEOUT_MS
    return DriveWatch(cfg, FakeIO(tracks), FakeRecording())


def expected_trip(watch: DriveWatch, tracks) -> supervision.Trip | None:
    drives = []
    for t in tracks:
        sw = t.statusword
        decoded = sw is not None and t.fresh
        state = cia402.state_from_statusword(sw) if decoded else None
        drives.append(
            supervision.DriveStatus(
                t.node_id,
                t.fresh,
                t.missed_run,
                sw,
                cia402.is_fault(sw) if decoded else False,
                cia402.is_operation_enabled(sw) if decoded else False,
                state.value if state else None,
                NOW_S - t.last_heartbeat_s,
            )
        )
    return supervision.check_drives(watch.limits, 7, drives)


CASES = [
    case
    for case in itertools.product(
        (True, False),  # fresh
        (ENABLED, ENABLED_WARNING, SWITCHED_ON, FAULT),
        (0.05, 0.999, 1.001, 5.0),  # heartbeat age, s
        (0, 1, 10_000),  # missed_run
    )
    if not (case[0] and case[3])  # a fresh drive has missed_run 0 (end_collect)
]


@pytest.mark.parametrize(("fresh", "word", "age_s", "missed"), CASES)
def test_check_trips_exactly_where_the_full_checks_do(fresh, word, age_s, missed):
    good = DriveTrack(1, statusword=ENABLED, counts=0, fresh=True, last_heartbeat_s=NOW_S)
    probe = DriveTrack(
        2,
        statusword=word,
        counts=0,
        fresh=fresh,
        missed_run=missed,
        last_heartbeat_s=NOW_S - age_s,
    )
    tracks = [good, probe]
    watch = watch_of(tracks)
    want = expected_trip(watch, tracks)
    if want is None:
        watch.check(7, NOW_S)
    else:
        with pytest.raises(Fault) as exc:
            watch.check(7, NOW_S)
        assert str(exc.value) == want.reason


def test_the_first_cycle_starts_the_heartbeat_ages():
    track = DriveTrack(1, statusword=ENABLED, counts=0, fresh=True, last_heartbeat_s=None)
    watch = watch_of([track])
    watch.check(0, NOW_S)
    assert track.last_heartbeat_s == NOW_S
    watch.check(1, NOW_S + TIMEOUT_MS / 1000.0 - 0.01)
    with pytest.raises(Fault, match="no heartbeat"):
        watch.check(2, NOW_S + TIMEOUT_MS / 1000.0 + 0.01)
