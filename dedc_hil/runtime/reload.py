"""Reload on SIGHUP: new gains and limits while the drives run; anything else is refused and
the old config kept.

The file is read and validated on a thread of its own (the control thread must never wait on
the disk); the loop takes the result at the top of a cycle, so a cycle runs with one set of
parameters. One reload at a time: SIGHUPs while one is read are one more reload after it (of
the file as it is then), so every RELOADING=1 gets its READY=1 and its outcome in /events,
and an older read never lands after a newer one.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from collections.abc import Callable

from dedc_hil.compose import controller_params
from dedc_hil.config import ConfigError, Scenario, load_controller_part
from dedc_hil.config.scenario import reload_event_text
from dedc_hil.control import controller as ctl
from dedc_hil.recorder.schemas import LogLevel
from dedc_hil.runtime.recording import Recording
from dedc_hil.runtime.report import Report
from dedc_hil.runtime.sdnotify import Notifier
from dedc_hil.threads import helper_thread

log = logging.getLogger("dedc_hil.daemon")

ReloadLoader = Callable[[], Scenario]
Reloaded = tuple[ctl.ControllerParams, Scenario]


class Reloader:
    def __init__(
        self,
        scenario_where: str,
        current: Callable[[], Scenario],
        notifier: Notifier,
        recording: Recording,
        report: Report,
        loader: ReloadLoader | None = None,
    ) -> None:
        self.scenario_where = scenario_where
        self._current = current  # the scenario running now (the drives' units filled in)
        self.notifier = notifier
        self.recording = recording
        self.report = report
        self._loader = loader
        self.requested = threading.Event()
        self._result: tuple[Reloaded | None, str] | None = None
        self._lock = threading.Lock()
        self._reading = False  # a worker is reading: the next request waits for its result

    def request(self) -> None:
        """Thread-safe (and signal-safe): the loop starts the reload at the next cycle."""
        self.requested.set()

    def poll(self) -> Reloaded | None:
        """At the top of a cycle: the new parameters once a reload is validated (None
        otherwise, also when it was rejected, which is logged here); else start a requested
        reload, unless one is being read."""
        with self._lock:
            result, self._result = self._result, None
        if result is None:
            if self.requested.is_set() and not self._reading:
                self._start()
            return None
        self._reading = False
        taken, text = result
        if taken is None:
            self.report.reloads_rejected += 1
            log.error("%s", text)
            self.recording.event(LogLevel.ERROR, text)
            self.notifier.reloaded(text)
            return None
        self.report.reloads += 1
        self.recording.info(text)
        self.notifier.reloaded(text)
        return taken

    def _start(self) -> None:
        self.requested.clear()
        self._reading = True
        self.notifier.reloading()
        self.recording.event(LogLevel.INFO, "SIGHUP: reloading gains and limits")
        helper_thread(self._worker, "dedc-hil-reload").start()

    def _worker(self) -> None:
        try:
            new = self._loader() if self._loader else self._load()
            taken = self._validate(new)
            result = (taken, reload_event_text(self.scenario_where, taken[1]))
        except ConfigError as exc:
            result = (None, f"reload rejected, old config kept: {exc}")
        except Exception as exc:  # noqa: BLE001 - a reload must never take the loop down
            result = (None, f"reload rejected, old config kept: {type(exc).__name__}: {exc}")
        with self._lock:
            self._result = result

    def _load(self) -> Scenario:
        where = self.scenario_where
        if where.startswith("embedded"):
            raise ConfigError(f"{where}: has no file to reload")
        return load_controller_part(where)

    def _validate(self, new: Scenario) -> Reloaded:
        """Only gains and limits may change while the drives are running."""
        old = self._current()
        if new.drive is None:
            new = dataclasses.replace(new, drive=old.drive)
        allowed = dataclasses.replace(
            new.controller,
            pd=_old_gains(new.controller.pd, old.controller.pd),
            consensus=_old_gains(new.controller.consensus, old.controller.consensus),
            current_limit_A=old.controller.current_limit_A,
        )
        masked = dataclasses.replace(new, controller=allowed, description=old.description)
        if masked != old:
            diff = [
                f.name
                for f in dataclasses.fields(Scenario)
                if getattr(masked, f.name) != getattr(old, f.name)
            ]
            raise ConfigError(
                f"{self.scenario_where}: {', '.join(diff)}: only controller gains "
                "(pd, consensus kp/kv) and current_limit_A may change on reload"
            )
        return controller_params(new), new


def _old_gains(new, old):
    """``new`` with the gains of ``old``: what is left to compare once gains may differ."""
    if new is None or old is None or type(new) is not type(old):
        return new
    names = {"kp", "kd", "kv"}
    kept = {f.name: getattr(old, f.name) for f in dataclasses.fields(old) if f.name in names}
    return dataclasses.replace(new, **kept)
