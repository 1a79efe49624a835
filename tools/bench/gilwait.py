"""How long the daemon's control thread waits for the GIL after its timer wakes it.

``rt.sleep_until_ns`` sleeps in ``clock_nanosleep`` through ctypes, which releases the GIL for
the call and takes it back after; in one process (the demo) another thread holding the GIL
then delays the cycle. Python cannot read the clock between the kernel's wake-up and the GIL,
so this probe compiles a ten-line C function that sleeps and stamps CLOCK_MONOTONIC before
returning (needs ``cc``; without it the probe says so and measures nothing). The wait is the
Python-side clock read after the call minus that stamp.
"""

from __future__ import annotations

import contextlib
import ctypes
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

from dedc_hil.runtime import rt

_SOURCE = r"""
#include <stdint.h>
#include <time.h>
int sleep_stamp(int64_t deadline_ns, int64_t *woke_ns) {
    struct timespec ts = { deadline_ns / 1000000000LL, deadline_ns % 1000000000LL };
    int err;
    while ((err = clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, 0)) == 4) {}
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    *woke_ns = now.tv_sec * 1000000000LL + now.tv_nsec;
    return err;
}
"""


@contextlib.contextmanager
def gil_wait_probe() -> Iterator[list[int] | None]:
    """While inside, every `rt.CycleClock` made with the default sleep records its GIL wait
    (ns) per sleep into the yielded list; None (and nothing patched) without a C compiler."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        yield None
        return
    with tempfile.TemporaryDirectory(prefix="dedc-gilwait-") as tmp:
        src, lib_path = Path(tmp) / "stamp.c", Path(tmp) / "libstamp.so"
        src.write_text(_SOURCE)
        built = subprocess.run(
            [cc, "-O2", "-shared", "-fPIC", "-o", str(lib_path), str(src)], capture_output=True
        )
        if built.returncode != 0:
            yield None
            return
        lib = ctypes.CDLL(str(lib_path))
        lib.sleep_stamp.argtypes = [ctypes.c_int64, ctypes.POINTER(ctypes.c_int64)]
        woke_ns = ctypes.c_int64()
        waits_ns: list[int] = []

        def sleep_until_ns(deadline_ns: int) -> None:
            if deadline_ns <= rt.monotonic_ns():
                return
            lib.sleep_stamp(deadline_ns, ctypes.byref(woke_ns))
            waits_ns.append(rt.monotonic_ns() - woke_ns.value)

        defaults = rt.CycleClock.__init__.__kwdefaults__
        old = defaults["sleep_until"]
        defaults["sleep_until"] = sleep_until_ns
        try:
            yield waits_ns
        finally:
            defaults["sleep_until"] = old
