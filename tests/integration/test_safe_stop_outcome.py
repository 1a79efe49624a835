"""The safe stop's outcome decides the run's: a stop that does not end the drives safely is a
FAULT, exit 1, with its reason in /events; a drive that leaves OPERATION ENABLED during the
ramp is never enabled again; one left powered after its PDOs stopped is disabled by SDO.
In process, virtual bus (from a review of the daemon's faults, 2026-12-24)."""

from __future__ import annotations

import errno
import os
import signal
import threading
import time

import can
import pytest
from can.interfaces.virtual import VirtualBus

from dedc_hil.config import ExitCode
from dedc_hil.runtime.lifecycle import Lifecycle
from tests.integration.test_daemon_support import (
    event_texts,
    hil_scenario,
    opens_once,
    run_hil,
    wait_for,
)


def _sigterm_when_cycling(d, cycles: int = 300) -> None:
    assert wait_for(lambda: d.report.cycles > cycles)
    os.kill(os.getpid(), signal.SIGTERM)
    assert wait_for(lambda: d.lifecycle.state is Lifecycle.STOPPING, 5, 0.0002)


def test_a_drive_that_left_operation_enabled_in_the_ramp_is_not_enabled_again():
    """Node 2 reports QUICK STOP ACTIVE (its own quick stop: 0x6007 on a heartbeat loss, a
    quick-stop input) in the middle of the ramp: from the cycle whose TPDO1 shows it, it gets
    controlword 0x02 and no current, never 0x0F, which in QUICK STOP ACTIVE is CiA 402's
    transition 16 back to OPERATION ENABLED (first: the ramp's 0x0F re-enabled it and drove
    it on; then, until a review of the stop on 2026-12-24, the cycle that showed it still
    sent 0x0F, its words being chosen before its TPDOs were read)."""
    from types import SimpleNamespace

    from dedc_hil.compose import controller_params
    from dedc_hil.runtime.cycle import Sample
    from dedc_hil.runtime.daemon_config import config_from_mapping
    from dedc_hil.runtime.safestop import SafeStop
    from tests.integration.test_daemon_support import REPO

    sent: list[tuple[list[int], list[int]]] = []
    cycle = [0]

    def collect(deadline, wait_for=None):
        cycle[0] += 1
        quick = 0x0217 if cycle[0] > 40 else 0x1237  # node 2 from the 41st ramp cycle on
        return Sample((0x1237, quick, 0x1237), (0, 0, 0), (0, 0, 0), (True, True, True))

    io = SimpleNamespace(
        node_ids=(1, 2, 3), names=("1", "2", "3"), active=True, any_active=True,
        tracks=[SimpleNamespace(missed_run=0)] * 3, drain=lambda: None, sync=lambda: None,
        collect=collect, take_events=lambda: [],
        command=lambda words, targets: sent.append((list(words), list(targets))),
    )  # fmt: skip
    recording = SimpleNamespace(
        event=lambda level, text: None, info=lambda text: None, log_time_ns=0
    )
    cfg = config_from_mapping({"stop": {"ramp_s": 0.1, "timeout_s": 0.05}}, REPO / "config")
    stop = SafeStop(cfg, io, SimpleNamespace(poll=lambda: None), recording, 0.001, False)
    params = controller_params(hil_scenario())
    stop.run("ramp", frozenset(), [1.0, 1.0, 1.0], params, 0)
    ramp = sent[:100]
    assert all(words[1] == 0x0F for words, _ in ramp[:40])
    assert all(words[1] == 0x02 and targets[1] == 0 for words, targets in ramp[40:]), ramp[40]
    assert all(words[0] == words[2] == 0x0F for words, _ in ramp)  # the others ramp on
    assert ramp[60][1][0] > 0
    # these drives never answer the shutdown (their statuswords are fixed): said, not hidden
    assert stop.problems == ["stop: shutdown not confirmed within 0.05 s by drive node(s) "
                             "['1', '2', '3']"]  # fmt: skip


class _LinkDown(VirtualBus):
    up = threading.Event()

    def send(self, msg, timeout=None):
        if not self.up.is_set():
            raise can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)
        super().send(msg, timeout)


def test_the_bus_lost_during_the_stop_is_a_fault_in_the_log(tmp_path):
    """The link goes down 50 ms into the ramp: the stop cannot end the drives, so the run is
    a FAULT, exit 1, and /events says why (before: 'shutdown confirmed by every answering
    drive' with none answering, 'finished', exit 0, nothing in the log)."""
    _LinkDown.up.set()

    def opener(**kwargs):
        kwargs.pop("interface")
        return _LinkDown(**kwargs)

    def during(d, emu):
        _sigterm_when_cycling(d)
        time.sleep(0.05)
        _LinkDown.up.clear()

    try:
        run = run_hil(
            tmp_path, hil_scenario(), duration_s=0, install_signals=True, during=during,
            bus_opener=opener,
        )  # fmt: skip
    finally:
        _LinkDown.up.set()
    assert run.report.exit_code == ExitCode.FAULT
    assert run.report.fault.startswith("stop: "), run.report.fault
    texts = event_texts(run.log)
    assert f"FAULT: {run.report.fault}" in texts
    assert not any("confirmed by every answering drive" in t for t in texts), texts


@pytest.mark.parametrize("words", [{"1": 0x0237}, {"1": 0x0217}, {"1": 0x0240}])
def test_powered_is_operation_enabled_or_quick_stop_active(words):
    from dedc_hil.runtime.safestop import powered

    assert powered(words) == ([] if words["1"] == 0x0240 else ["1"])


def test_a_drive_left_powered_without_its_pdos_is_disabled_by_sdo(tmp_path):
    """Node 1 is sent to PRE-OPERATIONAL mid-run: no PDOs, so the fault's stop cannot
    command it, and it stays in QUICK STOP ACTIVE. At the end it is disabled by SDO (0x6040
    = 0x00) and read back SWITCH ON DISABLED (before: left QUICK STOP ACTIVE, powered)."""

    def during(d, emu):
        assert wait_for(lambda: d.report.cycles > 300)
        with can.Bus(interface="virtual", channel=d.cfg.bus.channel) as b:
            b.send(can.Message(arbitration_id=0, data=bytes([0x80, 1]), is_extended_id=False))

    run = run_hil(tmp_path, hil_scenario(duration_s=1.0), during=during)
    assert run.report.exit_code == ExitCode.FAULT
    assert "drive node 1: heartbeat reports NMT PRE_OPERATIONAL" in run.report.fault
    texts = event_texts(run.log)
    assert (
        "drive node 1: QUICK STOP ACTIVE after the stop: disable voltage 0x6040 = 0x00 by SDO"
        in texts
    )
    assert run.report.final_statuswords == {1: 0x0240, 2: 0x0240, 3: 0x0240}
    # the summary's held TPDOs are the loop's (the logged cycles' and the one that tripped,
    # one per drive at most), not also the stop's after them (before: 6 here, for none logged)
    missed = run.log.cycles.missed
    logged = 0 if missed is None else int(missed.sum())
    assert logged <= run.report.missed_tpdo <= logged + 3, (run.report.missed_tpdo, logged)


def test_a_sigterm_after_configuration_enables_nothing(tmp_path, monkeypatch):
    """SIGTERM while the realtime knobs are applied, after the check at CONFIGURED and before
    the CiA 402 walk: the daemon stops without enabling a drive (before: it enabled them,
    then shut them down)."""
    from dedc_hil.runtime import daemon as daemon_mod

    apply = daemon_mod.rt.apply_realtime

    def then_sigterm(settings):
        os.kill(os.getpid(), signal.SIGTERM)
        return apply(settings)

    monkeypatch.setattr(daemon_mod.rt, "apply_realtime", then_sigterm)
    run = run_hil(tmp_path, hil_scenario(), duration_s=0, install_signals=True)
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    texts = event_texts(run.log)
    assert "stopping: signal SIGTERM" in texts
    assert not any(t.startswith("drives OPERATION ENABLED") for t in texts), texts
    assert run.report.cycles == 0


def test_a_sigterm_while_the_bus_is_off_is_said_as_itself(tmp_path):
    """The interface is gone (every reopen fails) and SIGTERM comes 0.3 s later: the fault
    says a stop was requested before the bus recovered (before: 'not recovered within
    10.0 s', 0.3 s in, and no word of the signal)."""
    opener = opens_once()

    def during(d, emu):
        assert wait_for(lambda: d.report.cycles > 200)
        d.units[0].bus.mark_bus_off("test: interface removed")
        time.sleep(0.3)
        os.kill(os.getpid(), signal.SIGTERM)

    run = run_hil(
        tmp_path, hil_scenario(), duration_s=0, install_signals=True, during=during,
        bus_opener=opener,
    )  # fmt: skip
    assert run.report.exit_code == ExitCode.FAULT
    assert run.report.fault == (
        "CAN bus off (test: interface removed): a stop was requested before it recovered"
    )


def test_the_bus_lost_in_the_last_cycle_of_a_run_is_a_fault(tmp_path):
    """The bus goes down while the last cycle of a --duration run sends its RPDOs: the loop
    ends by its count before it sees the bus down, so the stop is where it shows. The run is
    a FAULT, exit 1, saying the drives are left to their own watchdogs (before, from a review
    of the stop on 2026-12-24: 'finished', exit 0, no stop tried and nothing in /events)."""

    def during(d, emu):
        io, bus = d.units[0].io, d.units[0].bus
        command = io._command

        def last_one_fails(words, torques):
            sent = command(words, torques)
            if d._seq == d.plan.n_cycles - 1:
                bus.mark_bus_off("send failed: test: Network is down")
            return sent

        io._command = last_one_fails

    run = run_hil(tmp_path, hil_scenario(duration_s=0.3), during=during)
    down = "stop: the bus is down: the drives' own watchdogs (RPDO, heartbeat) stop them"
    assert run.report.exit_code == ExitCode.FAULT
    assert run.report.fault == down
    texts = event_texts(run.log)
    assert "stopping: run complete" in texts
    assert f"FAULT: {down}" in texts


def test_a_drive_that_faults_during_the_stop_makes_the_run_a_fault(tmp_path):
    """Node 2 faults (encoder, EMCY 0x7305) in the ramp of a run that ended by its duration:
    its power stage is off at the end, but a drive fault is exit 1 (DESIGN.md) and the EMCY
    is the reason (before, from a review of the stop on 2026-12-24: 'finished', exit 0, the
    EMCY a warning only)."""
    from sim_device.config import FaultSpec

    # 300 cycles, then the stop's ramp of 200 (stop.ramp_s 0.2): its 50th cycle or so
    fault = FaultSpec(kind="drive_fault", nodes=(2,), from_cycle=350, fault="encoder")
    run = run_hil(tmp_path, hil_scenario(duration_s=0.3), faults=(fault,))
    assert run.report.exit_code == ExitCode.FAULT
    assert run.report.fault == "stop: drive node 2: EMCY 0x7305 register 0x81 during the stop"
    texts = event_texts(run.log)
    assert "stopping: run complete" in texts
    assert "stop: drive node 2 in FAULT during the stop (statusword 0x0208)" in texts
    assert run.report.final_statuswords[2] == 0x0208  # read back: FAULT, the power stage off


def test_a_drive_in_fault_at_the_start_is_said_with_its_code_before_its_reset(
    tmp_path, monkeypatch
):
    """Node 2 is in FAULT (overcurrent, 0x2310) when the daemon enables the drives (a fault
    an NMT reset does not clear on a real drive; the emulator's reset does, so it faults
    after the configuration here): the CiA 402 walk resets it, as a master does, and /events
    says which drive was in FAULT and why (before, from a review of the stop on 2026-12-24:
    reset without a word, its code lost)."""
    from dedc_hil.fieldbus.bringup import Bringup

    emulators, configure = [], Bringup.configure

    def then_fault(self):
        info = configure(self)
        emulators[0].nodes[1].raise_named_fault("overcurrent")
        return info

    monkeypatch.setattr(Bringup, "configure", then_fault)
    run = run_hil(tmp_path, hil_scenario(duration_s=0.1), before=emulators.append)
    assert run.report.exit_code == ExitCode.OK, run.report.fault
    texts = event_texts(run.log)
    said = [t for t in texts if "at the start" in t]
    assert said == [
        "drive node 2 was in FAULT at the start, error code 0x2310: fault reset by the CiA 402 "
        "walk"
    ]
    assert texts.index(said[0]) < next(
        i for i, t in enumerate(texts) if t.startswith("drives OPERATION ENABLED")
    )
