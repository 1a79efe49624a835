"""A drive profile checked against its EDS, offline: what `dedc-hil check` and `dedc-hil run`
refuse before anything is sent (CiA 301 / 402 rules a drive would answer with an SDO abort,
found here in one pass, one problem per line).

Each problem is (file, object, what is wrong); the caller adds the nodes that use the profile.
`load_eds` is also bring-up's: the object dictionary of each node, refused where it lacks an
object the profile needs.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from canopen.objectdictionary import ObjectDictionary, ODArray, ODRecord, ODVariable

from dedc_hil.config import ConfigError
from dedc_hil.fieldbus import cia402, pdo, profile
from dedc_hil.fieldbus import eds as eds_mod
from dedc_hil.fieldbus.profile import (
    TYPE_BITS,
    DriveProfile,
    UnitObjects,
    eds_unit_objects,
    units_of,
)

PDO_MAX_BITS = pdo.MAX_BITS  # 8 bytes

# Objects this daemon reads or writes whatever the profile; an EDS without one of them
# describes another device. A profile adds its PDOs' and unit objects (`required_objects`).
REQUIRED_OBJECTS: dict[int, str] = {
    0x1000: "device type",
    0x1017: "producer heartbeat time",
    0x6040: "controlword",
    0x6041: "statusword",
    0x6060: "modes of operation",
    0x6061: "modes of operation display",
    0x6064: "position actual value",
    0x6071: "target torque",
    0x6075: "motor rated current",
}
OBJECT_NAMES = {
    **REQUIRED_OBJECTS,
    0x606C: "velocity actual value",
    0x6072: "max torque",
    0x6073: "max current",
    0x6076: "motor rated torque",
    0x6077: "torque actual value",
    0x608F: "position encoder resolution",
    0x6091: "gear ratio",
}


# -- the EDS bring-up loads: complete, the right device, the shapes it reads ------------


def required_objects(prof: DriveProfile) -> dict[int, str]:
    """The objects an EDS must have for this profile: the daemon's own, its PDOs' comm and
    mapping parameters, its mapped and unit objects."""
    out = dict(REQUIRED_OBJECTS)
    for direction, specs in (("tx", prof.tpdo), ("rx", prof.rpdo)):
        kind = "TPDO" if direction == "tx" else "RPDO"
        for s in specs:
            out[profile.comm_index(s, direction)] = f"{kind}{s.number} communication parameter"
            out[profile.map_index(s, direction)] = f"{kind}{s.number} mapping"
    for index in sorted(prof.objects()):
        out.setdefault(index, OBJECT_NAMES.get(index, "object of the profile"))
    return out


def load_eds(path: str | Path, node_id: int, prof: DriveProfile | None = None) -> ObjectDictionary:
    """The drive's object dictionary; ConfigError when it is unreadable or another device's."""
    path = Path(path)
    od = eds_mod.read(path, node_id)
    prof = prof or profile.load_profile(profile.DEFAULT_PROFILE)
    needed = required_objects(prof)
    missing = [f"{i:#06x} {name}" for i, name in needed.items() if i not in od]
    if missing:
        raise ConfigError(
            f"{path}: not a CiA 402 CST drive EDS: lacks {', '.join(missing[:4])}"
            + (f" and {len(missing) - 4} more" if len(missing) > 4 else "")
        )
    return od


def eds_device_type(od: ObjectDictionary) -> int | None:
    """0x1000 as the EDS gives it (None: no DefaultValue, CiA 301's then)."""
    obj = od[0x1000]
    default = getattr(obj, "default", None) if isinstance(obj, ODVariable) else None
    return None if default is None else int(default)


def check_eds(path: str | Path, device_type: int, prof: DriveProfile | None = None) -> None:
    """The checks done before the bus is opened: readable, complete, the right device type
    (its profile number, bits 0-15: `cia402.same_device_profile`; the rest is `warnings`')."""
    prof = prof or profile.load_profile(profile.DEFAULT_PROFILE)
    od = load_eds(path, 1, prof)
    default = eds_device_type(od)
    if default is not None and not cia402.same_device_profile(default, device_type):
        raise ConfigError(
            f"{path}: 0x1000 device type: EDS says {default:#010x}, "
            f"the config expects {device_type:#010x} (another device profile, bits 0-15)"
        )
    # CiA 301 makes the PDO parameters RECORDs and CiA 402 0x608F / 0x6091 ARRAYs; vendors'
    # EDS files use either for any of them, and the SDO access is the same: sub-indices.
    with_subs = [i for i in required_objects(prof) if 0x1400 <= i <= 0x1BFF]
    with_subs += [i for i in (0x608F, 0x6091) if i in prof.unit_objects()]
    for index in with_subs:
        if not isinstance(od[index], ODRecord | ODArray):
            raise ConfigError(
                f"{path}: {index:#06x}: expected a record or an array with sub-indices"
            )


class Problem(NamedTuple):
    file: str
    obj: str  # "0x6077", "TPDO2", "units", ...
    what: str


def _access(var) -> str:
    return getattr(var, "access_type", "?")


def _mapping_problems(prof: DriveProfile, prof_file: str, od, eds_name: str) -> list[Problem]:
    out = []
    for direction, specs in (("tx", prof.tpdo), ("rx", prof.rpdo)):
        kind = "TPDO" if direction == "tx" else "RPDO"
        for spec in specs:
            name = f"{kind}{spec.number}"
            bits = sum(TYPE_BITS[m.type] for m in spec.map)
            if bits > PDO_MAX_BITS:
                out.append(
                    Problem(prof_file, name, f"maps {bits // 8} bytes; a PDO carries at most 8")
                )
            for m in spec.map:
                obj = f"{m.index:#06x}" + (f":{m.sub:02X}" if m.sub else "")
                var = eds_mod.variable(od, m.index, m.sub)
                if var is None:
                    out.append(Problem(prof_file, obj, f"{name}: missing from the EDS {eds_name}"))
                    continue
                if not var.pdo_mappable:
                    out.append(
                        Problem(prof_file, obj, f"{name}: not PDO-mappable (EDS PDOMapping=0)")
                    )
                if direction == "tx" and not var.readable:
                    out.append(
                        Problem(prof_file, obj, f"{name}: not readable (AccessType={_access(var)})")
                    )
                if direction == "rx" and not var.writable:
                    out.append(
                        Problem(prof_file, obj, f"{name}: not writable (AccessType={_access(var)})")
                    )
                eds_bits = eds_mod.TYPE_BITS.get(var.data_type)
                signed = m.type.startswith("i")
                if eds_bits != TYPE_BITS[m.type] or (var.data_type in eds_mod.SIGNED) != signed:
                    has = f"{eds_bits}-bit" if eds_bits else "a non-integer"
                    out.append(
                        Problem(
                            prof_file,
                            obj,
                            f"{name}: mapped as {m.type}, the EDS has {has} "
                            f"{'signed' if var.data_type in eds_mod.SIGNED else 'unsigned'} type",
                        )
                    )
    return out


def _fixed_problems(
    prof: DriveProfile, prof_file: str, eds_path: str, nodes: tuple[int, ...], rpdo_type: int
) -> list[Problem]:
    """A read-only mapping, COB-ID or transmission type (`eds.read_only_targets`) whose EDS
    default is not what the profile needs (a COB-ID's default may name $NODEID, so each node
    is asked): bring-up would stop there. One problem per PDO, naming the first node it
    fails on where it does not fail on all."""
    failing: dict[str, list[tuple[int, str]]] = {}
    for n in nodes:
        od = eds_mod.read(eds_path, n)
        no_rtr = {
            comm: eds_mod.default_of(od, comm, 1) or 0
            for comm in (profile.comm_index(spec, "tx") for spec in prof.tpdo)
        }
        for step, writes in profile.mapping_writes(prof, n, rpdo_type, no_rtr):
            fixed = eds_mod.read_only_targets(od, profile.final_values(writes))
            for (index, sub), wanted in fixed.items():
                held = eds_mod.default_of(od, index, sub)
                if held is not None and held != wanted:
                    what = eds_mod.fixed_mismatch(index, sub, held, wanted)
                    failing.setdefault(step.split()[0], []).append((n, what))  # TPDO1: ...
                    break  # the first is enough to see the PDO is not the drive's
    return [
        Problem(prof_file, name, what if len(fails) == len(nodes) else f"node {n}: {what}")
        for name, fails in failing.items()
        for n, what in fails[:1]
    ]


def _sdo_problems(prof: DriveProfile, prof_file: str, od, eds_name: str) -> list[Problem]:
    out = []
    for w in prof.startup_sdo:
        obj = f"{w.index:#06x}" + (f":{w.sub:02X}" if w.sub else "")
        var = eds_mod.variable(od, w.index, w.sub)
        if var is None:
            out.append(Problem(prof_file, obj, f"startup SDO: missing from the EDS {eds_name}"))
        elif not var.writable:
            out.append(
                Problem(prof_file, obj, f"startup SDO: read-only (AccessType={_access(var)})")
            )
        elif not eds_mod.value_fits(var, w.value):
            out.append(Problem(prof_file, obj, f"startup SDO: value {w.value} does not fit"))
    return out


def _unit_problems(prof: DriveProfile, prof_file: str) -> list[Problem]:
    p, t = prof.position, prof.torque
    stated = [
        ("position.counts_per_rev", p.counts_per_rev),
        ("position.gear_ratio", p.gear_ratio),
        ("torque.rated_torque", t.rated_torque),
    ]
    out = [
        Problem(prof_file, name, f"must be > 0, got {value}")
        for name, value in stated
        if value != "drive" and not value > 0
    ]
    if out:
        return out
    defaults = eds_unit_objects(prof)
    if not _all_given(prof, defaults):
        # read from the drive at bring-up: an EDS may leave them to the motor's nameplate
        # (Elmo: 0x6075 / 0x6076 rw, default 0). Only a scenario that names the profile for
        # simulate or the emulator needs them, and its resolution says so.
        return out
    try:  # the values the drive holds by default, through the one conversion of the run
        units_of(prof, defaults, prof_file)
    except ConfigError as exc:
        out.append(Problem(prof_file, "units", str(exc).removeprefix(f"{prof_file}: ")))
    return out


def _all_given(prof: DriveProfile, obj: UnitObjects) -> bool:
    """Whether the EDS gives every unit object the profile reads from the drive (positive)."""
    read = [obj.rated_current_mA]
    if prof.position.counts_per_rev == "drive":
        read += [obj.encoder_increments, obj.motor_revolutions]
    if prof.position.gear_ratio == "drive":
        read += [obj.gear_motor_revs, obj.gear_shaft_revs]
    if prof.torque.rated_torque == "drive" and prof.torque.torque_constant_Nm_per_A is not None:
        read.append(obj.rated_torque_mNm)
    return all(v is not None and v > 0 for v in read)


def stays_valid(prof: DriveProfile, eds_path: str) -> list[Problem]:
    """PDOs of the EDS the profile does not name that are valid by default with a read-only
    COB-ID: bring-up cannot make them invalid (it warns), so they take bus time the load
    figure does not count. Not a refusal: how often a drive sends one is its own."""
    od = eds_mod.read(eds_path)
    out = []
    for name, comm in profile.unnamed_pdos(prof, od):
        var, cob = eds_mod.variable(od, comm, 1), eds_mod.default_of(od, comm, 1)
        if var is None or var.writable or cob is None or cob & cia402.PDO_INVALID:
            continue
        what = (
            "valid, COB-ID read-only: bring-up cannot disable it, and the bus load figure "
            "does not count its frames"
        )
        out.append(Problem(eds_path, name, what))
    return out


def warnings(prof: DriveProfile, eds_path: str, device_type: int | None = None) -> list[Problem]:
    """What bring-up will warn of and go on: the PDOs that stay valid (`stays_valid`), an
    0x60C2 it cannot write the cycle to (no sub-index of the two), unless a startup SDO writes
    its value, and a device type (``device_type``: the config's) that differs from the EDS's
    only in its additional information (bits 16-31)."""
    out = stays_valid(prof, eds_path)
    od = eds_mod.read(eds_path)
    default = eds_device_type(od)
    if (
        device_type is not None
        and default is not None
        and default != device_type
        and cia402.same_device_profile(default, device_type)  # else refused (`check_eds`)
    ):
        what = (
            f"EDS says {default:#010x}, the config expects {device_type:#010x}: the same "
            "device profile (bits 0-15), other additional information (bits 16-31); taken"
        )
        out.append(Problem(eds_path, "0x1000", what))
    gap = eds_mod.interpolation_time_gap(od) if 0x60C2 in od else None
    if gap is not None and prof.startup_value(0x60C2, 1) is None:
        what = (
            f"no sub-index {gap}: bring-up does not write the cycle to the interpolation "
            "time period; give it in startup_sdo"
        )
        out.append(Problem(eds_path, "0x60c2", what))
    return out


def problems(
    prof: DriveProfile,
    prof_file: str,
    eds_path: str,
    device_type: int,
    nodes: tuple[int, ...] = (1,),
    rpdo_type: int = 1,
) -> list[Problem]:
    """Everything wrong with running ``prof`` on the ``nodes`` described by ``eds_path``, the
    RPDOs with transmission type ``rpdo_type`` (the config's, by the cycle's mode)."""
    try:
        od = eds_mod.read(eds_path)
    except ConfigError as exc:
        return [Problem(eds_path, "EDS", str(exc).removeprefix(f"{eds_path}: "))]
    mapped = {m.index for s in (*prof.tpdo, *prof.rpdo) for m in s.map}
    written = {w.index for w in prof.startup_sdo}
    out = [
        Problem(eds_path, f"{index:#06x}", f"{name}: missing from the EDS")
        for index, name in required_objects(prof).items()
        if index not in od and index not in mapped | written
    ]
    out += _mapping_problems(prof, prof_file, od, eds_path)
    if not out:  # every object of the mapping is in the EDS
        out += _fixed_problems(prof, prof_file, eds_path, nodes, rpdo_type)
    out += _sdo_problems(prof, prof_file, od, eds_path)
    out += _unit_problems(prof, prof_file)
    if not out:
        try:  # the device type and the records' shapes: bring-up's own check
            check_eds(eds_path, device_type, prof)
        except ConfigError as exc:
            out.append(Problem(eds_path, "EDS", str(exc).removeprefix(f"{eds_path}: ")))
    return out
