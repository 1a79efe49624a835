# A drive whose PDO mapping is fixed (its EDS makes 0x1600 and 0x1A00 read-only, as many small
# drives ship): the profile states the mapping as the drive has it. Bring-up writes nothing to a
# read-only object: it reads what the drive holds and stops, naming the object, where that is
# not the profile's (`dedc-hil check` compares with the EDS's DefaultValue already).
# TPDO1 = statusword + position, no torque actual value; otherwise as cst_default.
name: fixed_mapping
eds: fixed_mapping.eds
tpdo:
  - number: 1
    map:
      - {index: 0x6041, type: u16}   # statusword
      - {index: 0x6064, type: i32}   # position actual, encoder counts
rpdo:
  - number: 1
    map:
      - {index: 0x6040, type: u16}   # controlword
      - {index: 0x6071, type: i16}   # target torque, per-mille of 0x6076
position:
  counts_per_rev: drive            # 0x608F:01 / 0x608F:02
torque:
  rated_torque: drive              # 0x6076
  torque_constant_Nm_per_A: null   # 1000 per-mille = 0x6075
