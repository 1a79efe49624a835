"""dedc-sim: CANopen CiA 402 (cyclic synchronous torque) drives emulated on one CAN bus.

Modules: ``emulator`` (all nodes of a bus, the bus loop, lockstep / realtime timing over
``links.LinkBank``), ``node`` (one drive: NMT, SDO via canopen's LocalNode, CiA 402, PDOs,
watchdog, EMCY), ``pdo`` (PDO parameters and their SDO rules), ``faults`` (fault injection),
``control`` (the AF_UNIX control socket), ``truth`` (ground truth sinks), ``config``
(config/sim.yaml), ``minimaster`` (a minimal master for tests and tools/bench/sim.py), and the
shared physics ``plant``, ``disturbance``, ``links``. Command line: ``dedc-sim`` /
``python -m sim_device``.
"""
