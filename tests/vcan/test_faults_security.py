"""Security of a running daemon on vcan0: it runs as an unprivileged user (nobody: no
capability, no group) with nothing but the CAN interface, and without `--live` it holds no
TCP or UDP socket at all (its socket fds are matched against /proc/net/{tcp,tcp6,udp,udp6,raw}).
"""

from __future__ import annotations

import os
import re
import shutil
import signal
from pathlib import Path

import pytest

from tests.vcan.test_faults_support import (
    Daemon,
    Sim,
    count_frames,
    daemon_config,
    fault_scenario,
)

NOBODY = 65534


def _socket_inodes(pid: int) -> set[int]:
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if m := re.fullmatch(r"socket:\[(\d+)\]", target):
            inodes.add(int(m.group(1)))
    return inodes


def _inet_inodes(pid: int) -> dict[str, set[int]]:
    out = {}
    for table in ("tcp", "tcp6", "udp", "udp6", "raw", "raw6"):
        path = Path(f"/proc/{pid}/net/{table}")
        if not path.exists():
            continue
        rows = path.read_text().splitlines()[1:]
        out[table] = {int(r.split()[9]) for r in rows if len(r.split()) > 9}
    return out


@pytest.mark.skipif(
    os.geteuid() != 0 or shutil.which("setpriv") is None, reason="needs root and setpriv"
)
def test_daemon_as_nobody_has_only_can_and_unix_sockets(tmp_path):
    for d in (tmp_path, *tmp_path.parents[:2]):
        os.chmod(d, 0o755)
    os.chown(tmp_path, NOBODY, NOBODY)
    scenario = fault_scenario(tmp_path, duration_s=60.0)
    sim = Sim(tmp_path, scenario, plan=[])
    try:
        config = daemon_config(tmp_path, cycle={"lockstep_timeout_s": 3.0})
        for f in tmp_path.glob("*.yaml"):
            os.chmod(f, 0o644)
        setpriv = ("setpriv", f"--reuid={NOBODY}", f"--regid={NOBODY}", "--clear-groups")
        daemon = Daemon(
            tmp_path,
            config,
            scenario,
            *("--mode", "lockstep", "--duration", "0"),
            name="nobody",
            prefix=setpriv,
        )
        proc = daemon.proc
        assert count_frames(0x080, 200) == 200, daemon.stderr()
        status = Path(f"/proc/{proc.pid}/status").read_text()
        uid = re.search(r"^Uid:\s+(\d+)\s+(\d+)", status, re.M).groups()
        caps = re.search(r"^CapEff:\s+(\w+)", status, re.M).group(1)
        sockets = _socket_inodes(proc.pid)
        inet = _inet_inodes(proc.pid)
        unix = {
            int(r.split()[6])
            for r in Path("/proc/net/unix").read_text().splitlines()[1:]
            if len(r.split()) > 6
        }
        proc.send_signal(signal.SIGTERM)
        rc = daemon.wait(30)
    finally:
        sim.stop()
    print(
        f"\ndaemon as uid {uid}: CapEff {caps}, {len(sockets)} sockets "
        f"({len(sockets & unix)} AF_UNIX, the rest AF_CAN/AF_NETLINK), inet: "
        + ", ".join(f"{t} {len(sockets & v)}" for t, v in inet.items())
    )
    assert uid == (str(NOBODY), str(NOBODY))
    assert int(caps, 16) == 0
    assert sockets, "no socket at all? the CAN socket should be there"
    for table, inodes in inet.items():
        assert not sockets & inodes, f"daemon holds a {table} socket"
    assert rc == 0, daemon.stderr()
