"""CiA 402's interpolation time period 0x60C2: the pair for a cycle, and what bring-up writes
to drives that constrain the index (Nanotec PD4 and Delta ASDA take only -3, Elmo's is
read-only, Kollmorgen AKD takes a new period only with both sub-indices written)."""

from __future__ import annotations

import logging
import re

import canopen
import pytest

from dedc_hil.fieldbus import eds as eds_mod
from dedc_hil.fieldbus.bringup import BringupError
from dedc_hil.fieldbus.interpolation import interpolation_time, write_cycle
from tests.unit.helpers import ROOT

DRIVE_EDS = ROOT / "config" / "drive.eds"  # 0x60C2:02 rw, default -3 (as Nanotec's EDS)


@pytest.mark.parametrize(
    ("period_s", "pair"),
    [
        (0.001, (1, -3)),
        (0.004, (4, -3)),
        (0.01, (10, -3)),  # before: (1, -2), which a drive that takes only ms refuses
        (0.02, (20, -3)),
        (0.25, (250, -3)),
        (0.3, (3, -1)),  # 300 ms: no u8 in ms
        (2.0, (2, 0)),
        (0.0005, (5, -4)),
        (0.0025, (25, -4)),
        (0.000125, (125, -6)),
    ],
)
def test_interpolation_time_is_in_ms_where_it_can_be(period_s, pair):
    value, index = interpolation_time(period_s)
    assert (value, index) == pair
    assert 1 <= value <= 255 and abs(value * 10.0**index - period_s) < 1e-12


@pytest.mark.parametrize("period_s", [0.0000005, 300.0, 0.0012345])
def test_interpolation_time_refuses_a_period_it_cannot_state(period_s):
    with pytest.raises(ValueError, match="0x60C2"):
        interpolation_time(period_s)


@pytest.mark.parametrize(
    ("period_s", "index", "expected"),
    [(0.002, -3, (2, -3)), (0.001, -4, (10, -4)), (0.0005, -4, (5, -4)), (0.01, -2, (1, -2))],
)
def test_interpolation_time_in_a_given_index(period_s, index, expected):
    assert interpolation_time(period_s, index) == expected


def test_interpolation_time_that_the_fixed_index_cannot_give():
    with pytest.raises(ValueError, match="at index -3"):
        interpolation_time(0.0005, -3)  # 0.5 ms in ms


class Drive:
    """One drive's 0x60C2 as SDO sees it (`Bringup.read` / `write`): what it holds, and an
    abort (a BringupError, as bring-up raises it) for an index it does not take."""

    def __init__(self, value: int = 1, index: int = -3, only_index: int | None = None):
        self.held = {1: value, 2: index}  # Nanotec's preset: 1 x 10^-3 s
        self.only_index = only_index
        self.reads: list[int] = []
        self.writes: list[tuple[int, int]] = []

    def read(self, n, index, sub, step):
        assert index == 0x60C2
        self.reads.append(sub)
        return self.held[sub]

    def write(self, n, index, sub, value, step):
        assert index == 0x60C2
        if sub == 2 and self.only_index is not None and value != self.only_index:
            raise BringupError(n, step, f"write {value:#x}: SDO abort 0x06090030")
        self.writes.append((sub, value))
        self.held[sub] = value

    @property
    def period_s(self) -> float:
        return self.held[1] * 10.0 ** self.held[2]


def _od(tmp_path, access: str = "rw"):
    """drive.eds, with 0x60C2:02's AccessType as given."""
    text = DRIVE_EDS.read_text()
    section = re.search(r"^\[60C2sub2\]\n(?:[^\n]+\n)*", text, flags=re.M)
    edited = section.group(0).replace("AccessType=rw", f"AccessType={access}")
    path = tmp_path / f"60c2_{access}.eds"
    path.write_text(text.replace(section.group(0), edited))
    return canopen.import_od(str(path), 1)


@pytest.mark.parametrize("period_s", [0.001, 0.01, 0.02, 0.255])
def test_a_drive_that_takes_only_ms_gets_the_cycle_in_ms(period_s):
    """Nanotec PD4 / Delta ASDA: :02 rw in the EDS, but only -3 taken. The cycle in ms is
    written as the value and the index the drive holds, -3, written back (before: 10 ms was
    (1, -2): aborted, the drive left at 1 ms while the cycle ran at 10)."""
    drive = Drive(only_index=-3)
    write_cycle(drive, 1, eds_mod.read(DRIVE_EDS), period_s)
    assert drive.reads == [2]  # the index first
    assert drive.writes == [(1, round(period_s * 1000)), (2, -3)]
    assert drive.period_s == pytest.approx(period_s)


@pytest.mark.parametrize(("period_s", "value"), [(0.001, 10), (0.0025, 25), (0.02, 200)])
def test_the_index_a_drive_holds_stays_where_the_cycle_is_whole_in_it(period_s, value):
    """A drive that counts in 100 µs (index -4): the value in its index, the index rewritten
    as it is (a drive that takes a period only with both written gets both)."""
    drive = Drive(value=10, index=-4, only_index=-4)
    write_cycle(drive, 1, eds_mod.read(DRIVE_EDS), period_s)
    assert drive.writes == [(1, value), (2, -4)]
    assert drive.period_s == pytest.approx(period_s)


def test_a_cycle_the_held_index_cannot_state_gets_a_new_pair():
    """0.5 ms is no whole number of ms: where :02 is writable the search picks 5 x 10^-4."""
    drive = Drive()
    write_cycle(drive, 1, eds_mod.read(DRIVE_EDS), 0.0005)
    assert drive.writes == [(1, 5), (2, -4)]


def test_a_read_only_index_is_read_and_only_the_value_written(tmp_path, caplog):
    """Elmo: :02 read-only (-3). The value in that index; where the cycle is no whole ms,
    nothing is written and the line says why (as before)."""
    od = _od(tmp_path, "ro")
    drive = Drive(value=1, index=-3)
    write_cycle(drive, 1, od, 0.002)
    assert (drive.reads, drive.writes) == ([2], [(1, 2)])
    drive = Drive(value=1, index=-3)
    with caplog.at_level(logging.WARNING, logger="dedc_hil.fieldbus.bringup"):
        write_cycle(drive, 1, od, 0.0005)
    assert drive.writes == []
    assert [r.getMessage() for r in caplog.records] == [
        "drive node 1: 0x60C2 not written: 0.0005 s is no 0x60C2 time period at index -3 "
        "(1..255 x 10^0..10^-6 s)"
    ]


def test_an_index_the_startup_sdos_gave_is_neither_read_nor_written():
    drive = Drive(value=1, index=-4)
    write_cycle(drive, 1, eds_mod.read(DRIVE_EDS), 0.001, given_index=-3)
    assert (drive.reads, drive.writes) == ([], [(1, 1)])


def test_a_period_no_index_can_state_writes_nothing(caplog):
    drive = Drive()
    with caplog.at_level(logging.WARNING, logger="dedc_hil.fieldbus.bringup"):
        write_cycle(drive, 1, eds_mod.read(DRIVE_EDS), 0.0012345)
    assert drive.writes == []
    assert "0x60C2 not written: 0.0012345 s is no 0x60C2 time period" in caplog.text
