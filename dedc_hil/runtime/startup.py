"""The daemon's side of bring-up (the CANopen steps themselves are `fieldbus.bringup`): who is
on the bus before anything is sent, the bring-up settings the daemon config implies, and the
drives' reported limits against the controller's.
"""

from __future__ import annotations

import logging
import time

import can
import numpy as np

from dedc_hil.config import ConfigError, Scenario
from dedc_hil.control import controller as ctl
from dedc_hil.control import start, units
from dedc_hil.fieldbus import cia402
from dedc_hil.fieldbus.bringup import Bringup, BringupSettings, DriveInfo
from dedc_hil.fieldbus.bus import FieldBus
from dedc_hil.recorder.schemas import LogLevel
from dedc_hil.runtime.daemon_config import ABORT_CONNECTION_OPTION, DaemonConfig, DrivesCfg
from dedc_hil.runtime.recording import Recording

log = logging.getLogger("dedc_hil.daemon")


def presence_check(
    bus: FieldBus,
    d: DrivesCfg,
    config_where: str,
    key: str = "drives.node_ids",
    label: str = "",
) -> None:
    """Listen before talking: heartbeats (or any frame) tell which drives are there.

    A wrong node id is a config error found before the daemon configures, resets or starts
    anything. A configured node that says nothing while others are heard
    is asked once whether it is there: one SDO read of 0x1000 (`ask_by_sdo`), which changes
    nothing on any device. It is silent by right when its heartbeat is off: CiA 301's default
    0x1017 is 0, so a drive power-cycled since the last run says nothing until configured
    while its neighbours still heartbeat at the rate the last run wrote. Only a node that
    does not answer that read either is refused: a wrong node id. If nobody is heard
    (heartbeats off until configured), the NMT reset and its boot-up timeout decide instead.
    """
    listen_s = d.presence_check_s
    if listen_s <= 0:
        return
    node_ids = d.node_ids
    heard: set[int] = set()
    end = time.monotonic() + listen_s
    while (left := end - time.monotonic()) > 0 and len(heard) < len(node_ids):
        msg = bus.recv(left)
        if msg is not None:
            heard.add(msg.arbitration_id & 0x7F)
    missing = [n for n in node_ids if n not in heard]
    if not missing:
        return
    if not heard:
        log.warning(
            "%sno drive heard within %.2f s (heartbeats off?); going on with NMT reset",
            label,
            listen_s,
        )
        return
    answered = ask_by_sdo(bus, missing, d.sdo_timeout_s)
    absent = [n for n in missing if n not in answered]
    if answered:
        log.info(
            "%snode %s silent within %.2f s (heartbeat off?) but answered an SDO read of "
            "0x1000: on the bus",
            label,
            _ids(sorted(answered)),
            listen_s,
        )
    if not absent:
        return
    bus.close()
    raise ConfigError(
        f"{config_where}: {key}: node {_ids(absent)} not on the bus (heard node "
        f"{_ids(sorted(heard))} within {listen_s} s; asked node {_ids(missing)} by one SDO "
        f"read of 0x1000 each (0x600+id): no answer within {d.sdo_timeout_s} s); nothing "
        "else was sent"
    )


def ask_by_sdo(bus: FieldBus, node_ids: list[int], timeout_s: float) -> set[int]:
    """Of ``node_ids``, those that answer an SDO upload of 0x1000:00 within ``timeout_s``: one
    request each, all sent at once, no retry. An abort answers too (the node is there).

    Raw frames, not bring-up's canopen client: that needs each node's EDS and its pump, and
    this runs before either exists (and must stay a single read per node)."""
    request = cia402.encode_sdo_upload(0x1000, 0)
    waiting = {}
    for n in node_ids:
        msg = can.Message(arbitration_id=cia402.sdo_rx_id(n), data=request, is_extended_id=False)
        if bus.send(msg):  # not sent (queue full, bus off): not asked, so not answered
            waiting[cia402.sdo_tx_id(n)] = n
    answered: set[int] = set()
    end = time.monotonic() + timeout_s
    while waiting and (left := end - time.monotonic()) > 0:
        msg = bus.recv(left)
        if msg is None:  # the timeout, or the bus gone
            break
        n = waiting.get(msg.arbitration_id)
        if n is not None and cia402.answers_sdo_upload(bytes(msg.data), 0x1000, 0):
            answered.add(n)
            del waiting[msg.arbitration_id]
    return answered


def _ids(nodes: list[int]) -> str:
    return ", ".join(map(str, nodes))


def bringup_settings(
    cfg: DaemonConfig,
    realtime: bool,
    tpdo_wait_s: float,
    config_where: str,
    profiles: tuple = (),
    period_s: float | None = None,
) -> BringupSettings:
    d = cfg.drives
    return BringupSettings(
        node_ids=d.node_ids,
        eds_path=d.eds,
        profiles=profiles,
        device_type=d.device_type,
        heartbeat_ms=d.heartbeat_ms,
        rpdo_transmission_type=d.rpdo_type(realtime),
        sync_window_us=(
            d.sync_window_us if d.sync_window_us is not None else max(1, round(tpdo_wait_s * 1e6))
        ),
        boot_timeout_s=d.boot_timeout_s,
        sdo_timeout_s=d.sdo_timeout_s,
        sdo_retries=d.sdo_retries,
        nmt_timeout_s=d.nmt_timeout_s,
        state_timeout_s=d.state_timeout_s,
        config_where=config_where,
        period_s=period_s,
        master_node_id=cfg.master.node_id,
        consumer_time_ms=cfg.master.consumer_ms,
        abort_connection_option=ABORT_CONNECTION_OPTION[cfg.master.abort_connection],
    )


def check_max_current(
    params: ctl.ControllerParams,
    names: list[str],
    info: list[DriveInfo],
    recording: Recording,
) -> None:
    """Warn when a drive clips below the controller's limit: the DE would then be fed a
    current that was not applied. ``info`` and ``names``: each link's drive, in link order.
    Compared in target torque's units (per-mille of 0x6076, as the controller's limit is):
    0x6073 is per-mille of 0x6075, which is the same only where the drive's full scale is its
    rated current."""
    n_max = params.per_mille_max
    if n_max is None:
        return
    for j, (name, i) in enumerate(zip(names, info, strict=True)):
        drive_max = i.limit_per_mille(float(params.rated_current_A[j]))  # the link's full scale
        if drive_max is not None and drive_max < n_max[j]:
            held = []
            if i.max_torque_per_mille is not None:
                held.append(f"0x6072 max torque {i.max_torque_per_mille}")
            if i.max_current_per_mille is not None:
                held.append(f"0x6073 max current {i.max_current_per_mille} per mille of 0x6075")
            recording.early(
                LogLevel.WARNING,
                f"{name}: its limit, {drive_max} per mille of target torque "
                f"({', '.join(held)}), is below the controller's ({n_max[j]} per mille): "
                "larger commands are clipped by the drive",
            )


def drive_summary(info: dict[int, DriveInfo]) -> str:
    return "; ".join(
        f"node {d.node_id}: 0x6075 {d.rated_current_mA} mA, 0x6076 {d.rated_torque_mNm} mNm, "
        f"0x608F {d.encoder_increments}/{d.motor_revolutions}, 0x6073 {d.max_current_per_mille}, "
        f"0x6072 {d.max_torque_per_mille}"
        for d in info.values()
    )


class StartRefused(ConfigError):
    """The scenario demands its start (start.require_q0) and a link is elsewhere: exit 2."""


def measured_positions(
    bringup: Bringup, node_ids: tuple[int, ...], counts_per_rev: np.ndarray
) -> np.ndarray:
    """Each link's position (rad) read by SDO (0x6064) while the drives are pre-operational.

    By SDO rather than from TPDO1s: no SYNC goes out before the drives are enabled (the first
    SYNC in lockstep is cycle 0), so no TPDO1 exists yet; an SDO read needs neither PDOs nor
    NMT start, and a refusal then leaves every drive pre-operational and unpowered.
    """
    counts = [bringup.read(n, 0x6064, 0, "position actual value 0x6064") for n in node_ids]
    return units.counts_to_rad(np.array(counts, dtype=np.int64), counts_per_rev)


def check_start(
    scenario: Scenario, node_ids: tuple[int, ...], y0_rad: np.ndarray, where: str
) -> None:
    """Refuse (StartRefused, one line) a demanded start the links are not at."""
    problem = start.refusal(
        scenario.trajectory.q0_rad,
        y0_rad,
        scenario.start.tolerance_rad,
        [f"link {j + 1} (drive node {n})" for j, n in enumerate(node_ids)],
    )
    if problem:
        raise StartRefused(f"{where}: {problem}; nothing was enabled")
