"""The safe stop stops waiting for drives that fall silent during it.

Seen in a CI run (test_faults_bus.py::test_emulator_killed_is_detected_within_max_missed_cycles,
2026-12-23): the emulator was killed between two drives' TPDO1s, so one drive was lost and the
other two were not yet; the lockstep ramp then waited `lockstep_timeout_s` (0.2 s) for them in
each of its 200 cycles, 40 s in all. A drive that gives no TPDO1 for more than
`cycle.max_missed_tpdo` cycles during the stop (the run's own limit for a lost drive) is not
waited for any more.
"""

from __future__ import annotations

import numpy as np

from dedc_hil.compose import controller_params
from dedc_hil.config import load_scenario
from dedc_hil.recorder.schemas import LogLevel
from dedc_hil.runtime.cycle import DriveTrack, Sample
from dedc_hil.runtime.demo import demo_config
from dedc_hil.runtime.safestop import SafeStop
from tests.integration.test_daemon_support import HIL_FIG9C

NODES = (1, 2, 3)


class SilentDrives:
    """CyclicIO's interface over drives that have stopped answering altogether."""

    node_ids = NODES
    names = NODES
    active = any_active = True  # the bus is up: its drives are silent

    def __init__(self):
        self.tracks = [DriveTrack(n) for n in NODES]
        self.waited_for: list[tuple[bool, ...]] = []
        self.commands = 0

    def drain(self):
        pass

    def sync(self):
        return True

    def collect(self, deadline_s, wait_for=None):
        self.waited_for.append(tuple(wait_for))
        for t in self.tracks:  # as end_collect counts a drive that did not report
            t.missed_run += 1
        return Sample((None,) * 3, None, (0,) * 3, (False,) * 3)

    def take_events(self):
        return []

    def command(self, words, targets):
        self.commands += 1
        return len(NODES)


class Petter:
    def poll(self, now_s=None):
        return False


class Recording:
    log_time_ns = 0

    def __init__(self):
        self.events: list[tuple[int, str]] = []

    def event(self, level, text):
        self.events.append((int(level), text))

    def info(self, text):  # as dedc_hil.runtime.recording.Recording.info, without the journal
        self.event(LogLevel.INFO, text)


def test_the_stop_drops_drives_that_fall_silent_and_still_commands_them():
    cfg = demo_config("lockstep", "virtual", "stop")
    limit = cfg.cycle.max_missed_tpdo
    io, recording = SilentDrives(), Recording()
    stop = SafeStop(cfg, io, Petter(), recording, 0.001, realtime=False)
    params = controller_params(load_scenario(HIL_FIG9C))

    stop.run("ramp", frozenset({2}), np.array([1.5, 1.4, 1.5]), params, seq=299)

    ramp_cycles = round(cfg.stop.ramp_s / 0.001)
    waiting = [w for w in io.waited_for if any(w)]
    assert io.waited_for[0] == (True, True, False)  # the lost drive was never waited for
    assert len(waiting) == limit + 1  # then the silent ones are dropped, as in the run
    assert io.commands > ramp_cycles  # every cycle still sends its RPDOs: the whole ramp
    warned = [text for _, text in recording.events if "not waited for any more" in text]
    assert warned == [
        f"stop: drive node(s) [1, 2] gave no TPDO1 for more than {limit} cycles: "
        "not waited for any more"
    ]
