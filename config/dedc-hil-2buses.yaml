# dedc-hil run on two CAN buses (issue 15): six links of hil_6arms_2buses, links 1-3 behind
# nodes 1-3 on vcan0, links 4-6 behind nodes 1-3 on vcan1, one cycle and one controller over
# all six. Every key not set here is the schema's default (config/dedc-hil.yaml documents
# them); with `buses:`, the `bus:` section and drives.node_ids / drives.profile are not used.
#
#   dedc-sim --scenario config/scenarios/hil_6arms_2buses.yaml --channel vcan0 --links 1-3 &
#   dedc-sim --scenario config/scenarios/hil_6arms_2buses.yaml --channel vcan1 --links 4-6 &
#   dedc-hil run --config config/dedc-hil-2buses.yaml --out run.mcap

scenario: scenarios/hil_6arms_2buses.yaml

buses:                       # in link order: the scenario's links map onto (bus, node)
  - interface: socketcan
    channel: vcan0
    bitrate: null            # null: as the interface is configured; a vcan has no bit time
    node_ids: [1, 2, 3]      # links 1, 2, 3
    reopen_initial_s: 0.1    # bus-off recovery of this bus (the others hold meanwhile)
    reopen_max_s: 2.0
    recover_timeout_s: 10.0
  - interface: socketcan
    channel: vcan1
    bitrate: null
    node_ids: [1, 2, 3]      # links 4, 5, 6: node ids may repeat on another bus
    profile: null            # null: drives.profile, else the scenario's drive section's
    reopen_initial_s: 0.1
    reopen_max_s: 2.0
    recover_timeout_s: 10.0

cycle:
  mode: lockstep
  duration_s: 0              # a service: until SIGTERM

faults:
  max_following_error_rad: 0.5
  max_saturated_s: 0.5

record:
  folder: /var/log/dedc-hil
