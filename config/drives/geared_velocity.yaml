# A drive behind a 5:1 gearbox that reports velocity: TPDO1 = statusword + position + torque
# actual, TPDO2 = 0x606C velocity actual; no 0x608F in its EDS, so the encoder resolution is
# stated here. The daemon uses the measured velocity instead of differencing positions.
#
# Units (CiA 402; the formulas in README "Drive profiles"):
#   0x6064 position: increments of the motor encoder, 4096 per motor revolution (stated);
#     0x6091 gear ratio 5 motor revs : 1 shaft rev (read from the drive), so one link
#     revolution is 4096 x 5 = 20480 increments: q_rad = counts x 2 pi / 20480.
#   0x606C velocity: i32, increments of the motor encoder per second (the same 20480 per link
#     revolution): dq_rad_s = v x 2 pi / 20480, quantised to 1 increment/s (0.31 mrad/s).
#   0x6071 / 0x6077 torque: per-mille of 0x6076, which the drive derives from 0x6075 (2 A),
#     so 1000 per-mille is 2 A. The plant's K is the torque constant seen at the link.
# Schema: dedc_hil/fieldbus/profile.py (DriveProfile).
name: geared_velocity
eds: geared_velocity.eds           # 0x6075 = 2000 mA, 0x6091 = 5/1, no 0x608F
tpdo:
  - number: 1
    transmission_type: 1           # every SYNC
    map:
      - {index: 0x6041, type: u16}   # statusword
      - {index: 0x6064, type: i32}   # position actual, motor encoder increments
      - {index: 0x6077, type: i16}   # torque actual, per-mille of 0x6076
  - number: 2
    cob_id: auto                   # 0x280 + node id
    transmission_type: 1           # every SYNC: the cycle waits for both TPDOs
    map:
      - {index: 0x606C, type: i32}   # velocity actual, increments/s
rpdo:
  - number: 1
    map:
      - {index: 0x6040, type: u16}   # controlword
      - {index: 0x6071, type: i16}   # target torque, per-mille of 0x6076
position:
  counts_per_rev: 4096             # stated: the EDS has no 0x608F
  gear_ratio: drive                # 0x6091:01 / 0x6091:02, read at bring-up
torque:
  rated_torque: drive
  torque_constant_Nm_per_A: null   # 0x6076 = K_t x 0x6075: 1000 per-mille = 0x6075
startup_sdo: []
limits:
  max_torque_per_mille: null
  read_max_current: true
