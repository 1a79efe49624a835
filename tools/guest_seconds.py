#!/usr/bin/env python3
"""Refresh tests/vcan/guest_seconds.txt from what `tools/test` printed.

The guests run pytest with ``--durations=0``; this sums each test file's setup, call and
teardown seconds (the systemd guest's tests/service as "systemd") and rewrites the weights
below the file's comment header. Usage:

    tools/test 2>&1 | tee /tmp/test.log
    .venv/bin/python tools/guest_seconds.py < /tmp/test.log
"""

from __future__ import annotations

import re
import sys
from collections import Counter
from pathlib import Path

WEIGHTS = Path(__file__).resolve().parents[1] / "tests" / "vcan" / "guest_seconds.txt"
DURATION = re.compile(
    r"^>?\s*([\d.]+)s (?:call|setup|teardown)\s+tests/(vcan|service)/(test_\w+\.py)::", re.M
)


def main() -> int:
    seconds: Counter[str] = Counter()
    for m in DURATION.finditer(sys.stdin.read()):
        seconds["systemd" if m[2] == "service" else m[3]] += float(m[1])
    if not seconds:
        print("guest_seconds: no pytest durations of tests/vcan or tests/service on stdin")
        return 1
    header = [line for line in WEIGHTS.read_text().splitlines() if line.startswith("#")]
    rows = [f"{name} {round(s)}" for name, s in seconds.most_common()]
    WEIGHTS.write_text("\n".join(header + rows) + "\n")
    print(f"guest_seconds: {len(rows)} weights, {sum(seconds.values()):.0f} s in all -> {WEIGHTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
