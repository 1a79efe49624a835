# dedc-hil run: the daemon's settings (schema: dedc_hil/runtime/daemon_config.py, DaemonConfig).
# Every key is optional. Relative paths are relative to this file's folder. The experiment
# (links, gains, trajectory, period, duration) is the scenario file's; command-line options
# override the keys they name. Values below are the schema's defaults except cycle.duration_s
# and the two control checks of faults:.

scenario: scenarios/hil_fig9c.yaml   # --scenario overrides
log_level: info                      # debug | info | warning | error (journald <N> prefixes)

bus:
  interface: socketcan       # any python-can interface (socketcan, virtual, pcan, ...); --interface
  channel: vcan0             # can0 on a lab bench; --channel
  bitrate: null              # the link's bit rate, for the bus-load check (null: 1 Mbit/s
                             # assumed; at most 1000000, classical CAN's top, ISO 11898-1);
                             # SocketCAN takes it from ip link, not from here;
                             # other python-can interfaces are opened with it
  reopen_initial_s: 0.1      # after a bus-off: first reopen attempt after this ...
  reopen_max_s: 2.0          # ... then doubling up to this
  recover_timeout_s: 10.0    # no working bus within this -> fault (exit 1); 0 = fault at once

# Several buses in one cycle (README "Several buses in one cycle"; config/dedc-hil-2buses.yaml):
# a list instead of bus: and drives.node_ids / drives.profile; the scenario's links map in order
# onto (bus, node), node ids may repeat on different buses, a channel appears at most once.
# buses:
#   - {interface: socketcan, channel: can0, bitrate: null, node_ids: [1, 2, 3]}   # links 1-3
#   - {interface: socketcan, channel: can1, bitrate: null, node_ids: [1, 2, 3],   # links 4-6
#      profile: null, reopen_initial_s: 0.1, reopen_max_s: 2.0, recover_timeout_s: 10.0}

drives:
  node_ids: [1, 2, 3]        # one drive per scenario link, in link order
  profile: null              # drive profile per node (config/drives/NAME.yaml): one name, a list
                             # per node, or null: the scenario's drive section's (cst_default)
  profile_folder: drives      # profile names are looked up here first (NAME.yaml), then shipped
  eds: null                  # null: each profile's EDS; a path: every node's object dictionary
  device_type: 0x00020192    # 0x1000: its device profile (bits 0-15, CiA 402) must match
  heartbeat_ms: 100          # producer heartbeat 0x1017 written to every drive (0 = off)
  heartbeat_timeout_ms: 1000 # no heartbeat for this long while cycling -> drive lost (0 = no check)
  rpdo_transmission_type: null  # 0x1400:02; null = 1 (act at next SYNC) in lockstep, 255 in realtime
  sync_window_us: null       # 0x1007 (if the EDS has it): a TPDO1 later than this is not sent;
                             # null = as long as the cycle waits for TPDOs, 0 = no window
  boot_timeout_s: 3.0        # NMT reset node -> boot-up message
  sdo_timeout_s: 0.5         # per SDO request ...
  sdo_retries: 2             # ... retried this many times
  nmt_timeout_s: 1.0         # NMT start -> a heartbeat saying OPERATIONAL
  state_timeout_s: 1.0       # per CiA 402 transition, and 0x6060 -> 0x6061

master:                      # the daemon as CANopen master (CiA 301 heartbeat producer)
  node_id: 127               # its heartbeat is 0x700 + node_id (0x77F), payload 0x05 operational
  heartbeat_ms: 50           # a python-can periodic task (SocketCAN: the kernel's broadcast
                             # manager: on time whatever the process does, gone when it dies);
                             # 0 = no heartbeat and no 0x1016 written
  consumer_time_ms: null     # 0x1016:01 on every drive = (node_id << 16) | this; null = 3 x
                             # heartbeat_ms (150 ms): a drive that hears no heartbeat this long ...
  abort_connection: quick_stop  # ... acts by 0x6007: quick_stop (3) | disable_voltage (2) | fault (1)

cycle:
  mode: lockstep             # lockstep (HIL against dedc-sim, deterministic) | realtime; --mode
  tpdo_deadline_fraction: 0.7   # realtime: the TPDO1s are due this fraction of a period after SYNC
  lockstep_timeout_s: 0.2    # lockstep: wait this long for a cycle's TPDO1s (no SYNC meanwhile:
                             # keep it well below the drives' SYNC timeout, 0.5 s in dedc-sim)
  max_missed_tpdo: 3         # hold a missing value up to this many cycles (counted), then fault
  duration_s: 0              # a service: until SIGTERM (the schema's default, null, is the
                             # scenario's duration_s); --duration S overrides
  status_interval_s: 1.0     # STATUS= to systemd and an info line this often
  sync: python               # realtime: python (clock_nanosleep) | kernel (SocketCAN BCM task,
  kernel_sync_periods: 20    # the loop woken by the SYNCs; at most this many unserviced)

faults:                      # quick_stop | disable | ramp (ramp: like a normal stop)
  on_drive_fault: quick_stop # a statusword reports FAULT or a drive leaves OPERATION ENABLED
  on_emcy: quick_stop        # an EMCY other than "error reset"; or log: log it and go on
                             # (for drives that send EMCYs for warnings: one that faults still
                             # stops the run, by its statusword, through on_drive_fault)
  on_lost_drive: ramp        # TPDOs missing too long or no heartbeat: ramp the others down
  # Loss of control, whatever the drives say (an encoder that freezes or jumps leaves a drive
  # OPERATION ENABLED with the current pinned at the limit): a position this far from its
  # reference (PD scenarios only), or a current at the controller's limit this long
  # (null = no check; the schema's default, for scenarios that run open loop on purpose).
  max_following_error_rad: 0.5
  max_saturated_s: 0.5
  on_control_fault: quick_stop

stop:                        # SIGTERM or the end of the run
  ramp_s: 0.2                # currents to 0 over this, through the current limit and 0.1 % path
  method: disable            # disable (controlword 0x06) | quick_stop (0x02, then 0x00)
  timeout_s: 1.0             # for the drives to report the new state

realtime:                    # each knob that the kernel refuses gives one warning, not an error
  priority: null             # SCHED_FIFO 1..99 of the control thread (LimitRTPRIO= in the unit)
  lock_memory: false         # mlockall (LimitMEMLOCK=infinity in the unit)
  cpus: null                 # e.g. [2]: CPU affinity of the control thread
  timer_slack_ns: 1          # prctl timer slack of the control thread (kernel default: 50 us)
  idle_poll: false           # true, with priority: its CPUs never halt (a core each; README)
  cpu_latency_us: null       # e.g. 0: no deep idle states while enabled (/dev/cpu_dma_latency)

record:
  folder: /var/log/dedc-hil  # must exist (the unit's LogsDirectory=) and take new files, as
                             # check and run prove before the bus; --out FILE.mcap instead
  can: false                 # raw frames on /can (sent and received, error frames included)
  queue_size: 8192           # records between the control thread and the writer; full = dropped
  chunk_span_s: 0.1          # zstd chunk closed after this much log time: a crash loses <= ~0.1 s
  chunk_kib: 768             # ... or at this size (before compression)
  rotate_mib: null           # new file after this size (name_0000.mcap, name_0001.mcap, ...)
  rotate_s: null             # ... or after this much log time
