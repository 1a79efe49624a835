"""config/dedc-hil.service: parsed with a tiny systemd-style parser, checked key by key."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

UNIT_PATH = Path(__file__).resolve().parents[2] / "config" / "dedc-hil.service"


def parse_unit(text: str) -> dict[str, dict[str, list[str]]]:
    """Sections -> key -> every value in order (systemd keys may repeat, unlike configparser's).

    Strict about what this unit uses: no line continuations, every line a comment, a
    [Section] or Key=Value.
    """
    sections: dict[str, dict[str, list[str]]] = {}
    current: dict[str, list[str]] | None = None
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        assert not line.endswith("\\"), f"line {number}: continuation lines are not used here"
        if match := re.fullmatch(r"\[(\w+)\]", line):
            current = sections.setdefault(match.group(1), {})
            continue
        match = re.fullmatch(r"([A-Za-z][A-Za-z0-9]*)=(.*)", line)
        assert match, f"line {number}: not Key=Value: {raw!r}"
        assert current is not None, f"line {number}: key before any section"
        current.setdefault(match.group(1), []).append(match.group(2).strip())
    return sections


@pytest.fixture(scope="module")
def unit() -> dict[str, dict[str, list[str]]]:
    return parse_unit(UNIT_PATH.read_text())


def _one(unit, section: str, key: str) -> str:
    values = unit[section].get(key)
    assert values is not None, f"[{section}] {key}= missing"
    assert len(values) == 1, f"[{section}] {key}= set {len(values)} times"
    return values[0]


SERVICE_KEYS = {
    "Type": "notify",
    "NotifyAccess": "main",
    "ExecStart": "/opt/dedc-hil/.venv/bin/dedc-hil run --config /etc/dedc-hil/dedc-hil.yaml",
    "ExecReload": "/bin/kill -HUP $MAINPID",
    "WatchdogSec": "2",
    "Restart": "on-failure",
    "RestartSec": "1",
    "TimeoutStopSec": "10",
    "User": "dedc-hil",
    "Group": "dedc-hil",
    "NoNewPrivileges": "yes",
    "ProtectSystem": "strict",
    "ProtectHome": "yes",
    "PrivateTmp": "yes",
    "ReadWritePaths": "/var/log/dedc-hil",
    "CapabilityBoundingSet": "",
    "ProtectKernelTunables": "yes",
    "ProtectControlGroups": "yes",
    "LockPersonality": "yes",
    "MemoryDenyWriteExecute": "yes",
    "SystemCallArchitectures": "native",
    "RestartPreventExitStatus": "2",
    "IPAddressDeny": "any",
    "SystemCallErrorNumber": "EPERM",
    "PrivateDevices": "yes",
    "ProtectClock": "yes",
    "ProtectKernelLogs": "yes",
    "ProtectKernelModules": "yes",
    "ProtectHostname": "yes",
    "ProtectProc": "invisible",
    "ProcSubset": "pid",
    "RestrictNamespaces": "yes",
    "RestrictSUIDSGID": "yes",
    "RemoveIPC": "yes",
    "PrivateMounts": "yes",
    "UMask": "0077",
}

# Measured with systemd 252: 5.0 MEDIUM before the hardening of issue 13, 1.3 OK after.
MAX_EXPOSURE = 1.3


@pytest.mark.parametrize(("key", "expected"), sorted(SERVICE_KEYS.items()))
def test_service_key(unit, key, expected):
    assert _one(unit, "Service", key) == expected


def test_address_families_are_exactly_can_unix_netlink(unit):
    families = _one(unit, "Service", "RestrictAddressFamilies").split()
    assert sorted(families) == ["AF_CAN", "AF_NETLINK", "AF_UNIX"]


def test_rt_limits_allow_sched_fifo_and_mlockall_without_capabilities(unit):
    rtprio = int(_one(unit, "Service", "LimitRTPRIO"))
    assert 1 <= rtprio <= 99
    assert _one(unit, "Service", "LimitMEMLOCK") == "infinity"


def test_no_capabilities_granted_and_the_alternative_is_documented(unit):
    assert "AmbientCapabilities" not in unit["Service"]
    text = UNIT_PATH.read_text()
    assert re.search(r"^#\s*AmbientCapabilities=CAP_SYS_NICE CAP_IPC_LOCK$", text, re.M)


def test_cpu_quota_is_off_and_explained(unit):
    assert "CPUQuota" not in unit["Service"]
    text = UNIT_PATH.read_text()
    assert "cpu.rt_runtime_us" in text
    assert re.search(r"^#.*CPUQuota=", text, re.M)


def test_unit_is_installable(unit):
    assert _one(unit, "Install", "WantedBy") == "multi-user.target"
    assert _one(unit, "Unit", "Description")


def test_parser_rejects_what_it_does_not_understand():
    with pytest.raises(AssertionError):
        parse_unit("[Service]\nType notify\n")
    with pytest.raises(AssertionError):
        parse_unit("Type=notify\n")
    assert parse_unit("[Service]\nA=1\nA=2\nB=\n") == {"Service": {"A": ["1", "2"], "B": [""]}}


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze")
def test_systemd_analyze_verify_is_clean(tmp_path):
    """systemd's own parser: any unknown key or bad value shows up on stderr.

    ExecStart points at a stand-in executable, since /opt/dedc-hil is not installed here and
    verify insists the binary exists; everything else is the file as shipped.
    """
    text = UNIT_PATH.read_text()
    text = re.sub(r"^ExecStart=.*$", "ExecStart=/bin/true", text, count=1, flags=re.M)
    copy = tmp_path / "dedc-hil.service"
    copy.write_text(text)
    done = subprocess.run(
        ["systemd-analyze", "verify", str(copy)], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    assert done.stderr.strip() == "", done.stderr


def test_realtime_stays_allowed_by_the_filter(unit):
    """SCHED_FIFO needs RestrictRealtime off and sched_setscheduler (@resources) allowed."""
    assert "RestrictRealtime" not in unit["Service"]
    allow, deny = unit["Service"]["SystemCallFilter"]
    assert allow == "@system-service"
    assert deny.startswith("~") and "@resources" not in deny and "@memlock" not in deny


def _analyze_security(path: Path) -> tuple[float, str]:
    done = subprocess.run(
        ["systemd-analyze", "security", "--offline=true", "--no-pager", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    match = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", done.stdout)
    assert match, done.stdout + done.stderr
    return float(match.group(1)), done.stdout


@pytest.mark.skipif(
    shutil.which("systemd-analyze") is None,
    reason="no systemd-analyze here (apt-get install systemd): exposure not measured",
)
def test_exposure_does_not_rise(tmp_path):
    exposure, report = _analyze_security(UNIT_PATH)
    assert exposure <= MAX_EXPOSURE, report
    # The measurement can fail: the same unit without its hardening block scores far worse.
    text = UNIT_PATH.read_text()
    bare = tmp_path / "dedc-hil.service"
    bare.write_text(
        text[: text.index("# --- hardening")] + "\n[Install]\nWantedBy=multi-user.target\n"
    )
    assert _analyze_security(bare)[0] > 5.0
