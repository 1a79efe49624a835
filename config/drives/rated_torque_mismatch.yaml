# A drive whose motor rated torque 0x6076 is the datasheet's (120 mN·m), not K_t x 0x6075
# (0.05 N·m/A x 2 A = 100 mN·m): CiA 402 target torque is per-mille of 0x6076, so 1000
# per-mille is 0.12 / 0.05 = 2.4 A, not the rated current's 2 A. A master that scaled by
# rated current would command 20 % too little.
# Layout as cst_default (TPDO1 statusword + position + torque, RPDO1 controlword + torque).
name: rated_torque_mismatch
eds: rated_torque_mismatch.eds     # 0x6075 = 2000 mA, 0x6076 = 120 mN·m, 0x608F = 2^20
tpdo:
  - number: 1
    map:
      - {index: 0x6041, type: u16}
      - {index: 0x6064, type: i32}
      - {index: 0x6077, type: i16}
rpdo:
  - number: 1
    map:
      - {index: 0x6040, type: u16}
      - {index: 0x6071, type: i16}
position:
  counts_per_rev: drive            # 0x608F
torque:
  rated_torque: drive              # 0x6076 (mN·m), read at bring-up
  torque_constant_Nm_per_A: 0.05   # the motor's K_t (datasheet): i = T / K_t
