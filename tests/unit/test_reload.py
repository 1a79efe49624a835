"""SIGHUP reloads one at a time (from a review of the reload, 2026-12-24): a second SIGHUP
while the first file is still being read started a second reader, both wrote one result
slot, and the first outcome was lost: two RELOADING=1 for one READY=1, two "reloading" lines
in /events for one outcome, and an older read could land after a newer one."""

from __future__ import annotations

import threading
from types import SimpleNamespace

from dedc_hil.config import load_scenario
from dedc_hil.runtime.reload import Reloader
from dedc_hil.runtime.report import Report
from tests.integration.test_daemon_support import HIL_FIG9C, wait_for


def test_sighups_while_a_reload_is_read_are_one_more_reload_after_it():
    scenario = load_scenario(HIL_FIG9C)
    gates = [threading.Event(), threading.Event()]
    reads: list[int] = []

    def loader():  # a slow disk: each read waits for its gate
        k = len(reads)
        reads.append(k)
        assert gates[k].wait(10)
        return scenario  # the running scenario, unchanged: a valid reload

    said: list[str] = []
    notifier = SimpleNamespace(
        reloading=lambda: said.append("RELOADING=1"),
        reloaded=lambda status=None: said.append("READY=1"),
    )
    recording = SimpleNamespace(
        event=lambda level, text: said.append(f"event: {text}"),
        info=lambda text: said.append(f"event: {text}"),
    )
    report = Report()
    r = Reloader("test.yaml", lambda: scenario, notifier, recording, report, loader=loader)

    r.request()
    assert r.poll() is None  # the first read starts
    r.request()
    r.request()
    assert r.poll() is None  # two more SIGHUPs while it reads: no second reader yet
    assert wait_for(lambda: reads == [0])
    assert said == ["RELOADING=1", "event: SIGHUP: reloading gains and limits"]

    taken = []
    gates[0].set()
    assert wait_for(lambda: taken.append(r.poll()) or taken[-1] is not None)
    assert r.poll() is None  # the SIGHUPs that came meanwhile: one more reload, now
    assert wait_for(lambda: reads == [0, 1])
    gates[1].set()
    assert wait_for(lambda: taken.append(r.poll()) or taken[-1] is not None)
    assert said.count("RELOADING=1") == said.count("READY=1") == 2, said
    assert report.reloads == 2 and report.reloads_rejected == 0
