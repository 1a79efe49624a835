# The emulated CiA 402 drive of dedc-sim as it always was: cyclic synchronous torque, TPDO1 =
# statusword + position + torque actual, RPDO1 = controlword + target torque, 0x608F encoder
# resolution, no gearbox. The drive derives its rated torque from its rated current
# (0x6076 = K_t x 0x6075), so 1000 per-mille of 0x6076 is 0x6075's current.
# Schema: dedc_hil/fieldbus/profile.py (DriveProfile).
name: cst_default
eds: ../drive.eds                  # relative to this file
tpdo:
  - number: 1
    cob_id: auto                   # 0x180 + node id
    transmission_type: 1           # on every SYNC
    map:
      - {index: 0x6041, type: u16}   # statusword
      - {index: 0x6064, type: i32}   # position actual, encoder counts
      - {index: 0x6077, type: i16}   # torque actual, per-mille of 0x6076
rpdo:
  - number: 1
    cob_id: auto                   # 0x200 + node id
    transmission_type: null        # the daemon's drives.rpdo_transmission_type
    map:
      - {index: 0x6040, type: u16}   # controlword
      - {index: 0x6071, type: i16}   # target torque, per-mille of 0x6076
position:
  counts_per_rev: drive            # 0x608F:01 / 0x608F:02
  gear_ratio: 1.0                  # direct drive
torque:
  rated_torque: drive              # 0x6076
  torque_constant_Nm_per_A: null   # the drive computes 0x6076 = K_t x 0x6075: 1000 = 0x6075
startup_sdo: []
limits:
  max_torque_per_mille: null       # 0x6072 not written
  read_max_current: true           # 0x6073
