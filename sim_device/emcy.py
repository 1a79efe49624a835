"""What an emulated drive says in its EMCYs: the faults it can be made to raise by name, and
the reason it gives in the first vendor byte (for logs and tests). `sim_device.node` raises
them; kept apart so the node's module holds its behaviour, not its vocabulary."""

from __future__ import annotations

from enum import IntEnum

from dedc_hil.fieldbus.cia402 import EmcyCode, ErrorRegister

# A drive fault raised by name (fault injection) -> (EMCY code, error register bits).
DRIVE_FAULTS: dict[str, tuple[int, int]] = {
    "generic": (EmcyCode.GENERIC, 0),
    "overcurrent": (EmcyCode.CONTINUOUS_OVER_CURRENT, ErrorRegister.CURRENT),
    "following_error": (EmcyCode.FOLLOWING_ERROR, ErrorRegister.DEVICE_PROFILE),
    "encoder": (EmcyCode.INCREMENTAL_SENSOR_1, ErrorRegister.MANUFACTURER),
    "communication": (EmcyCode.COMMUNICATION, ErrorRegister.COMMUNICATION),
}


class Reason(IntEnum):
    """First vendor byte of an EMCY: why the drive raised it (for logs and tests)."""

    NONE = 0
    RPDO_TIMEOUT = 1
    MASTER_HEARTBEAT = 2
    SYNC_TIMEOUT = 3
    NMT_LEFT_OPERATIONAL = 4
    OVERCURRENT = 5
    ENCODER = 6
    INJECTED = 7
    PDO_LENGTH = 8
    SYNC_LENGTH = 9


def reason_name(reason: int) -> str:
    try:
        return Reason(reason).name.lower()
    except ValueError:
        return str(reason)
