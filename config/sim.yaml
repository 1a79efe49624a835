# dedc-sim: the emulated CiA 402 drives as bus devices (schema: sim_device/config.py, SimConfig).
# The experiment itself (links, period, loads, disturbances, drive units) comes from a scenario
# file (--scenario, or `scenario:` below; its plant part: a file without a controller will do);
# without one the emulator runs the Table II links at period_s with no load. Relative paths are
# relative to this file's folder.

node_ids: [1, 2, 3]          # link j of the scenario is behind node_ids[j]
eds: null                    # null: each link's drive profile's EDS (config/drives/*.yaml);
                             # a path: the object dictionary of every node instead
mode: lockstep               # lockstep: one period per SYNC; realtime: CLOCK_MONOTONIC
interface: socketcan         # python-can interface; --interface overrides
channel: vcan0               # --channel overrides
heartbeat_ms: 100            # 0x1017 at boot (0 = no heartbeat)
heartbeat_off_nodes: []      # nodes with 0x1017 = 0 (CiA 301's default) at boot and after a
                             # reset until written: a drive power-cycled since the last run
interpolation_time_index: null  # the only 0x60C2:02 the drives take (Nanotec, Delta: -3);
                             # null: any index whose pair is the cycle
boot_mapping: profile        # PDOs at power-on: the drive profile's (stored before), or
                             # eds: the EDS's DefaultValues (out of the box)

scenario: null               # e.g. scenarios/fig9c_consensus_de.yaml
period_s: 0.001              # without a scenario
plant: null                  # without a scenario: {links: [{K, J, B, ...}, ...]}; null = the
                             # Table II links of scenarios/fig9a_pd.yaml (B from Table I)

drive:                       # for scenarios without drive units (drive: null); or
  encoder_counts_per_rev: 4096   # {profile: NAME} (config/drives/NAME.yaml)
  rated_current_A: 2.0           # 0x6075 = 2000 mA
  rated_torque_Nm: null          # 0x6076; null = K * rated current, per link

watchdog:                    # while a drive is enabled: quick stop, current 0, FAULT, EMCY
  max_syncs_without_rpdo: 10     # EMCY 0x8250 (RPDO timeout); 0 = off
  sync_timeout_s: 0.5            # no SYNC this long -> EMCY 0x8100; 0 = off
  master_node_id: 127            # heartbeat consumer 0x1016 sub1 = (id << 16) | timeout
  master_heartbeat_timeout_ms: 0 # EMCY 0x8130 once the master's heartbeat was seen; 0 = off

checks:
  overcurrent_trip_syncs: 0      # SYNCs above 0x6073 before EMCY 0x2310; 0 = off
  encoder_max_step_counts: 0     # a larger jump between samples -> EMCY 0x7305; 0 = off

faults:                      # fault injection: off by default
  seed: 0                        # RNG of drop_tpdo / delay_tpdo
  control_socket: null           # AF_UNIX stream socket (0600), one JSON request per line
  plan: []                       # active from the start, e.g.
  #  - {kind: drop_tpdo, nodes: [2], probability: 0.01}
  #  - {kind: delay_tpdo, nodes: [1], from_cycle: 1000, until_cycle: 1100, delay_s: 0.002}
  #  - {kind: glitch_encoder, nodes: [3], from_cycle: 2000, until_cycle: 2001, counts: 500}
  #  - {kind: freeze_encoder, nodes: [1], t_s: 2.0}
  #  - {kind: drive_fault, nodes: [2], t_s: 3.0, fault: overcurrent}
  #  - {kind: silent, nodes: [3], from_cycle: 4000}
  #  - {kind: wrong_dlc, nodes: [1], from_cycle: 10, until_cycle: 20, dlc: 6}
  #  - {kind: flood, rate_hz: 2000, can_id: 0x7F0, from_cycle: 0, until_cycle: 5000}
  on_sigusr1: []                 # injected from "now" on SIGUSR1; SIGUSR2 clears every fault

truth:                       # /sim/truth (t, q, dq, i, d_in, d_out) every period
  enabled: false
  path: null                     # --truth FILE.mcap enables it
