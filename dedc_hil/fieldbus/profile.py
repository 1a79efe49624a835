"""Drive profiles: one YAML file per drive type (config/drives/NAME.yaml), as data.

As ros2_canopen's bus.yml and ethercat_driver_ros2's drive YAML describe a drive: its EDS, the
PDOs it is run with (which objects, COB-ID "auto" or given, transmission type), how the cyclic
values become SI units, startup SDO writes and the limits to read or write. The schema is the
config loader's (frozen dataclasses, one-line errors, exit 2). The same file serves the daemon
(bring-up writes the mapping, the cycle decodes with `codecs`), the emulator (its object
dictionary, default mapping and unit objects) and `simulate` (`link_units`), so the three
agree on every bit.

Units, as CiA 402 defines them: 0x6064 position in encoder counts of the motor, 0x608F
increments per motor revolution (or ``counts_per_rev`` stated), 0x6091 gear ratio motor revs :
shaft revs (or stated); 0x606C velocity in counts/s; 0x6071/0x6077 per-mille of 0x6076 rated
torque, turned into current by the torque constant K_t.
"""

from __future__ import annotations

import dataclasses
import struct
from collections.abc import Container, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from dedc_hil.config import ConfigError, DriveUnits, Scenario, load, rule
from dedc_hil.fieldbus import pdo
from dedc_hil.fieldbus.cia402 import PDO_NO_RTR
from dedc_hil.resources import shipped

PROFILES_DIR = shipped("drives")
DEFAULT_EDS = str(shipped("drive.eds"))  # the default profile's (config/drive.eds)
DEFAULT_PROFILE = "cst_default"

# The objects whose meaning the cycle knows (CiA 402); a TPDO may carry others (ignored), an
# RPDO only these (the daemon has nothing else to send).
STATUSWORD, POSITION, VELOCITY, TORQUE = 0x6041, 0x6064, 0x606C, 0x6077
CONTROLWORD, TARGET_TORQUE = 0x6040, 0x6071
TX_NEEDED = (STATUSWORD, POSITION)
RX_KNOWN = (CONTROLWORD, TARGET_TORQUE)

ObjType = Literal["u8", "i8", "u16", "i16", "u32", "i32"]
TYPE_BITS = {"u8": 8, "i8": 8, "u16": 16, "i16": 16, "u32": 32, "i32": 32}


@dataclass(frozen=True)
class MappedObject:
    index: int = rule(ge=0x1000, le=0xFFFF)
    type: ObjType
    sub: int = rule(0, ge=0, le=255)

    @property
    def entry(self) -> pdo.PdoEntry:
        return pdo.PdoEntry(self.index, self.sub, TYPE_BITS[self.type])


@dataclass(frozen=True)
class PdoSpec:
    """One PDO as the drive is run with it (TPDOn / RPDOn, n = ``number``)."""

    number: int = rule(ge=1, le=4)
    map: tuple[MappedObject, ...] = rule(min_len=1, max_len=8)
    cob_id: int | Literal["auto"] = "auto"  # auto: the pre-defined set (0x180 + 0x100 (n-1) + id)
    # None: TPDO 1 (every SYNC); RPDO the daemon's drives.rpdo_transmission_type
    transmission_type: int | None = rule(None, ge=0, le=255)


@dataclass(frozen=True)
class PositionUnits:
    counts_per_rev: int | Literal["drive"] = "drive"  # drive: 0x608F:01 / 0x608F:02
    gear_ratio: float | Literal["drive"] = 1.0  # motor revs per link rev; drive: 0x6091:01 / :02


@dataclass(frozen=True)
class TorqueUnits:
    rated_torque: float | Literal["drive"] = "drive"  # N·m (datasheet), or drive: 0x6076 mN·m
    # None: the drive derives 0x6076 = K_t x 0x6075 itself, so 1000 per-mille = 0x6075
    torque_constant_Nm_per_A: float | None = rule(None, gt=0)


@dataclass(frozen=True)
class SdoWrite:
    index: int = rule(ge=0x1000, le=0xFFFF)
    value: int
    sub: int = rule(0, ge=0, le=255)


@dataclass(frozen=True)
class Limits:
    max_torque_per_mille: int | None = rule(None, ge=0, le=0xFFFF)  # 0x6072 written if given
    read_max_current: bool = True  # 0x6073 read (where the EDS has it) and checked


@dataclass(frozen=True)
class DriveProfile:
    name: str
    eds: str  # relative to the profile file
    tpdo: tuple[PdoSpec, ...] = rule(min_len=1, max_len=4)
    rpdo: tuple[PdoSpec, ...] = rule(min_len=1, max_len=4)
    position: PositionUnits = PositionUnits()
    torque: TorqueUnits = TorqueUnits()
    startup_sdo: tuple[SdoWrite, ...] = ()
    limits: Limits = Limits()
    description: str = ""

    def check(self):
        for field_name, specs in (("tpdo", self.tpdo), ("rpdo", self.rpdo)):
            numbers = [s.number for s in specs]
            if len(set(numbers)) != len(numbers):
                return (field_name, f"PDO numbers must be distinct, got {numbers}")
        tx = [m.index for s in self.tpdo for m in s.map]
        for index in TX_NEEDED:
            if index not in tx:
                return ("tpdo", f"{index:#06x} must be mapped (the cycle reads it)")
        rx = [m.index for s in self.rpdo for m in s.map]
        for index in rx:
            if index not in RX_KNOWN:
                return ("rpdo", f"{index:#06x}: the daemon only sends 0x6040 and 0x6071")
        if TARGET_TORQUE not in rx or CONTROLWORD not in rx:
            return ("rpdo", "0x6040 and 0x6071 must be mapped")
        return None

    @property
    def velocity_measured(self) -> bool:
        return any(m.index == VELOCITY for s in self.tpdo for m in s.map)

    def startup_value(self, index: int, sub: int) -> int | None:
        """What the startup SDOs leave in ``index:sub`` (the last one written), or None: the
        lab's value, which bring-up does not replace with one of its own (0x60C2's cycle)."""
        written = [w.value for w in self.startup_sdo if (w.index, w.sub) == (index, sub)]
        return written[-1] if written else None

    def objects(self) -> set[int]:
        """Every object the profile maps, writes or reads for its units."""
        out = {m.index for s in (*self.tpdo, *self.rpdo) for m in s.map}
        out |= {w.index for w in self.startup_sdo}
        out |= set(self.unit_objects())
        return out

    def unit_objects(self) -> tuple[int, ...]:
        """The objects bring-up reads for the units (the others are stated in the file)."""
        out = [0x6075]
        if self.position.counts_per_rev == "drive":
            out.append(0x608F)
        if self.position.gear_ratio == "drive":
            out.append(0x6091)
        if self.torque.rated_torque == "drive" or self.torque.torque_constant_Nm_per_A is None:
            out.append(0x6076)
        return tuple(out)


def profile_candidates(name: str, folder: str | Path | None = None) -> tuple[Path, ...]:
    """The files a profile reference may mean, in the order they are searched: a file
    (``x.yaml``, relative to the working directory) is itself; a name is ``folder/NAME.yaml``
    (a config's own profile folder: a user's edited or added profile), then the shipped
    config/drives/NAME.yaml."""
    if name.endswith((".yaml", ".yml")):
        return (Path(name),)
    local = () if folder is None else (Path(folder) / f"{name}.yaml",)
    return (*local, PROFILES_DIR / f"{name}.yaml")


def profile_path(name: str) -> Path:
    """A profile named by its file (``x.yaml``, relative to the working directory) or by its
    name in config/drives/."""
    return profile_candidates(name)[-1]


def find_profile(name: str, folder: str | Path | None) -> str:
    """A profile name as the file it means: ``folder/NAME.yaml`` where a config's own
    profile folder has it, else the name (the shipped one). Files (``x.yaml``) stay as they
    are."""
    if folder is None or name.endswith((".yaml", ".yml")):
        return name
    local = profile_candidates(name, folder)[0]
    return str(local) if local.is_file() else name


def with_profiles_from(scenario: Scenario, folder: str | Path | None) -> Scenario:
    """The scenario with its drive section's profile names looked up in ``folder`` first."""
    per_link = scenario.drive_units()
    if per_link is None or folder is None:
        return scenario
    found = tuple(
        d if d.profile is None else dataclasses.replace(d, profile=find_profile(d.profile, folder))
        for d in per_link
    )
    return scenario if found == per_link else dataclasses.replace(scenario, drive=found)


_CACHE: dict[Path, tuple[float, DriveProfile]] = {}


def load_profile(name: str, folder: str | Path | None = None) -> DriveProfile:
    """The profile, with its EDS path made absolute (ConfigError naming the file): the first
    of `profile_candidates` that is a file. Found nowhere, the error names every file looked
    for, in order (a typo in an exported config's name is not only the shipped folder's)."""
    candidates = profile_candidates(name, folder)
    path = next((c for c in candidates if c.is_file()), None)
    if path is None:
        if len(candidates) == 1:
            raise ConfigError(f"{candidates[0]}: drive profile not found")
        looked = ", then ".join(map(str, candidates))
        raise ConfigError(f"{name}: drive profile not found (looked for {looked})")
    key = path.resolve()
    mtime = key.stat().st_mtime
    hit = _CACHE.get(key)
    if hit is not None and hit[0] == mtime:
        return hit[1]
    prof: DriveProfile = load(DriveProfile, path)
    eds = Path(prof.eds)
    prof = dataclasses.replace(prof, eds=str(eds if eds.is_absolute() else key.parent / eds))
    _CACHE[key] = (mtime, prof)
    return prof


def profile_file(name: str) -> str:
    return str(profile_path(name))


# -- PDO identities --------------------------------------------------------------------------


def cob_id(spec: PdoSpec, direction: pdo.Direction, node_id: int) -> int:
    if spec.cob_id != "auto":
        return spec.cob_id
    base = 0x180 if direction == "tx" else 0x200
    return base + 0x100 * (spec.number - 1) + node_id


def comm_index(spec: PdoSpec, direction: pdo.Direction) -> int:
    return pdo.COMM_INDEX[direction] + spec.number - 1


def map_index(spec: PdoSpec, direction: pdo.Direction) -> int:
    return pdo.MAP_INDEX[direction] + spec.number - 1


def codecs(prof: DriveProfile, direction: pdo.Direction, node_id: int) -> tuple[pdo.Codec, ...]:
    """The precompiled packer of each of the profile's PDOs in ``direction`` for this node."""
    specs = prof.tpdo if direction == "tx" else prof.rpdo
    return tuple(
        pdo.Codec(
            cob_id(s, direction, node_id),
            tuple(m.index for m in s.map),
            struct.Struct("<" + "".join(pdo.TYPE_FORMAT[m.type] for m in s.map)),
        )
        for s in specs
    )


def frame_dlcs(node_ids: tuple[int, ...], profiles: tuple[DriveProfile, ...]) -> list[int]:
    """The data lengths of one cycle's frames (fieldbus.busload): a SYNC, then every TPDO and
    RPDO of every node's profile (() = the default profile for all)."""
    profiles = profiles or (load_profile(DEFAULT_PROFILE),) * len(node_ids)
    sizes = [
        c.size
        for n, prof in zip(node_ids, profiles, strict=True)
        for direction in ("tx", "rx")
        for c in codecs(prof, direction, n)
    ]
    return [0, *sizes]  # SYNC: no counter (DESIGN.md)


TPDO_EVERY_SYNC = 1


def trans_type(spec: PdoSpec, direction: pdo.Direction, rpdo_default: int) -> int:
    if spec.transmission_type is not None:
        return spec.transmission_type
    return TPDO_EVERY_SYNC if direction == "tx" else rpdo_default


def mapping_writes(
    prof: DriveProfile,
    node_id: int,
    rpdo_default: int = 1,
    tpdo_no_rtr: Mapping[int, int] | None = None,
) -> tuple[tuple[str, tuple[tuple[int, int, int], ...]], ...]:
    """Per PDO, (step name, the SDO writes that map it) in CiA 301's order: invalidate the
    COB-ID, transmission type, count 0, the entries, the count, the valid COB-ID.

    ``tpdo_no_rtr``: TPDO communication index -> its COB-ID as the drive holds it, whose bit
    30 (`PDO_NO_RTR`, the only bit taken) is written back with the COB-ID (absent: 0)."""
    out = []
    for direction, specs in (("tx", prof.tpdo), ("rx", prof.rpdo)):
        for spec in specs:
            comm, mapping = comm_index(spec, direction), map_index(spec, direction)
            cob = cob_id(spec, direction, node_id)
            if direction == "tx" and tpdo_no_rtr:
                cob |= tpdo_no_rtr.get(comm, 0) & PDO_NO_RTR
            writes = [
                (comm, 1, pdo.PDO_INVALID | cob),
                (comm, 2, trans_type(spec, direction, rpdo_default)),
                (mapping, 0, 0),
            ]
            writes += [(mapping, i, m.entry.to_u32()) for i, m in enumerate(spec.map, start=1)]
            writes += [(mapping, 0, len(spec.map)), (comm, 1, cob)]
            kind = "TPDO" if direction == "tx" else "RPDO"
            name = f"{kind}{spec.number} mapping 0x{comm:04X}/0x{mapping:04X}"
            out.append((name, tuple(writes)))
    return tuple(out)


def final_values(writes: Iterable[tuple[int, int, int]]) -> dict[tuple[int, int], int]:
    """(index, sub) -> the value each object holds once ``writes`` are done: its last."""
    return {(index, sub): value for index, sub, value in writes}


def default_mapping(
    prof: DriveProfile, node_id: int, tpdo_no_rtr: Mapping[int, int] | None = None
) -> list[tuple[int, int, int]]:
    """The object values a drive holds once mapped as the profile says (the emulator's boot
    values): the last value each object gets in `mapping_writes`."""
    final: dict[tuple[int, int], int] = {}
    for _, writes in mapping_writes(prof, node_id, tpdo_no_rtr=tpdo_no_rtr):
        final.update(final_values(writes))
    return [(i, s, v) for (i, s), v in final.items()]


def unnamed_pdos(prof: DriveProfile, od: Container[int]) -> Iterator[tuple[str, int]]:
    """The PDOs of an object dictionary that the profile does not name, as (TPDOn / RPDOn,
    communication index)."""
    for direction, specs in (("tx", prof.tpdo), ("rx", prof.rpdo)):
        kind = "TPDO" if direction == "tx" else "RPDO"
        ours = {comm_index(spec, direction) for spec in specs}
        first = pdo.COMM_INDEX[direction]
        for comm in range(first, first + 512):
            if comm not in ours and comm in od:
                yield f"{kind}{comm - first + 1}", comm


# -- units ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class UnitObjects:
    """The unit objects' values as a drive holds them (read by SDO, or the EDS defaults)."""

    rated_current_mA: int  # 0x6075
    rated_torque_mNm: int | None  # 0x6076
    encoder_increments: int | None = None  # 0x608F:01
    motor_revolutions: int | None = None  # 0x608F:02
    gear_motor_revs: int | None = None  # 0x6091:01
    gear_shaft_revs: int | None = None  # 0x6091:02


def units_of(prof: DriveProfile, obj: UnitObjects, where: str) -> DriveUnits:
    """A link's DriveUnits from its profile and the drive's unit objects (one function for
    the daemon, the emulator and simulate: the same bits)."""
    p = prof.position
    if p.counts_per_rev == "drive":
        if not obj.encoder_increments or not obj.motor_revolutions:
            raise ConfigError(f"{where}: 0x608F encoder resolution: needs two positive values")
        if obj.encoder_increments % obj.motor_revolutions:
            raise ConfigError(
                f"{where}: 0x608F = {obj.encoder_increments}/{obj.motor_revolutions}: not a "
                "whole number of increments per revolution"
            )
        cpr = obj.encoder_increments // obj.motor_revolutions
    else:
        cpr = p.counts_per_rev
    if p.gear_ratio == "drive":
        if not obj.gear_motor_revs or not obj.gear_shaft_revs:
            raise ConfigError(f"{where}: 0x6091 gear ratio: needs two positive values")
        gear = obj.gear_motor_revs / obj.gear_shaft_revs
    else:
        gear = float(p.gear_ratio)
    t = prof.torque
    if t.rated_torque == "drive":
        rated_torque = None if obj.rated_torque_mNm is None else obj.rated_torque_mNm / 1000.0
    else:
        rated_torque = float(t.rated_torque)
    if obj.rated_current_mA <= 0 or cpr <= 0 or gear <= 0:
        raise ConfigError(f"{where}: 0x6075, counts per revolution and gear must be positive")
    if t.torque_constant_Nm_per_A is not None and not rated_torque:
        raise ConfigError(f"{where}: 0x6076 motor rated torque: must be positive")
    return DriveUnits(
        profile=prof.name,
        encoder_counts_per_rev=cpr,
        rated_current_A=obj.rated_current_mA / 1000.0,
        rated_torque_Nm=rated_torque,
        torque_constant_Nm_per_A=t.torque_constant_Nm_per_A,
        gear_ratio=gear,
        velocity_measured=prof.velocity_measured,
    )


def eds_unit_objects(prof: DriveProfile) -> UnitObjects:
    """The unit objects as the profile's EDS gives them by default (the emulator boots so)."""
    from dedc_hil.fieldbus import eds as eds_mod

    od = eds_mod.read(prof.eds)

    def default(index: int, sub: int = 0) -> int | None:
        return eds_mod.default_of(od, index, sub)

    return UnitObjects(
        rated_current_mA=default(0x6075) or 0,
        rated_torque_mNm=default(0x6076),
        encoder_increments=default(0x608F, 1),
        motor_revolutions=default(0x608F, 2),
        gear_motor_revs=default(0x6091, 1),
        gear_shaft_revs=default(0x6091, 2),
    )


def gear_fraction(ratio: float) -> tuple[int, int] | None:
    """0x6091 as (motor revs, shaft revs) for a ratio; None for a direct drive."""
    if ratio == 1.0:
        return None
    from fractions import Fraction

    f = Fraction(ratio).limit_denominator(0xFFFF)
    return f.numerator, f.denominator


def resolve_units(d: DriveUnits, where: str) -> DriveUnits:
    """A scenario's drive entry with every number: a profile's from its EDS defaults."""
    if d.resolved:  # bare units, or a profile's already read (a log's effective scenario)
        return d
    prof = load_profile(d.profile)
    units = units_of(prof, eds_unit_objects(prof), f"{profile_file(d.profile)}")
    # the reference as given (a file, or a shipped name), not the profile's own name field:
    # the emulator loads the drive's EDS and mapping from it again
    return dataclasses.replace(units, profile=d.profile)


def resolve_scenario(scenario: Scenario, where: str = "scenario") -> Scenario:
    """The scenario with one resolved DriveUnits per link (None stays None)."""
    per_link = scenario.drive_units()
    if per_link is None or all(d.resolved for d in per_link):
        return scenario
    resolved = tuple(resolve_units(d, where) for d in per_link)
    return dataclasses.replace(scenario, drive=resolved)


def profile_names(scenario: Scenario) -> tuple[str, ...] | None:
    """The profile of each link of the scenario (the default for bare units), or None."""
    per_link = scenario.drive_units()
    if per_link is None:
        return None
    return tuple(d.profile or DEFAULT_PROFILE for d in per_link)
