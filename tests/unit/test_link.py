"""`link.tustin_ss` is scipy.signal's Tustin of tf2ss, bit for bit, without importing it.

The service and the emulator import `dedc_hil.control.link` at every start; scipy.signal takes
seconds to import on a slow machine (9.7 s for `dedc-hil run` in the vcan-vm guest, 3.8 s of
it scipy.signal), so the DE's filters are discretised by a copy of scipy's steps. The copy
must give exactly scipy's numbers: every logged figure and the lockstep HIL = simulate
identity rest on them.
"""

from __future__ import annotations

import subprocess
import sys
import warnings

import numpy as np
import pytest
from scipy import signal

from dedc_hil.config import load_scenario
from dedc_hil.control.link import tustin_ss
from dedc_hil.resources import shipped


def scipy_tustin_ss(num, den, period_s):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", signal.BadCoefficients)  # trimmed leading zeros
        a, b, c, d = signal.tf2ss(np.asarray(num, float), np.asarray(den, float))
    ad, bd, cd, dd, _ = signal.cont2discrete((a, b, c, d), period_s, method="bilinear")
    return ad, bd[:, 0], cd[0, :], float(dd[0, 0])


def assert_same(ours, theirs):
    for x, y in zip(ours[:3], theirs[:3], strict=True):
        assert x.shape == y.shape and x.dtype == y.dtype
        assert np.array_equal(x, y), (x, y)
    assert type(ours[3]) is float and ours[3] == theirs[3]


def shipped_filters():
    """What the DE discretises for every shipped scenario: C(s) at the scenario's period,
    as `control.de` hands it to `tustin_ss` (recorded on the way)."""
    from dedc_hil import compose
    from dedc_hil.control import de

    seen = []

    def record(num, den, period_s):
        seen.append((num.copy(), den.copy(), period_s))
        return tustin_ss(num, den, period_s)

    de._tustin.cache_clear()
    de.tustin_ss, original = record, de.tustin_ss
    try:
        for path in sorted(shipped("scenarios").glob("*.yaml")):
            compose.controller_params(load_scenario(path))
    finally:
        de.tustin_ss = original
        de._tustin.cache_clear()
    assert seen, "no shipped scenario with a DE"
    return seen


@pytest.mark.parametrize("num, den, period_s", shipped_filters())
def test_the_shipped_de_filters_are_scipys(num, den, period_s):
    assert_same(tustin_ss(num, den, period_s), scipy_tustin_ss(num, den, period_s))


def test_random_proper_filters_are_scipys():
    rng = np.random.default_rng(14)
    for _ in range(2000):
        n_den = int(rng.integers(1, 7))
        n_num = int(rng.integers(1, n_den + 1))
        den = rng.normal(size=n_den) * 10.0 ** rng.integers(-4, 5, size=n_den)
        num = rng.normal(size=n_num) * 10.0 ** rng.integers(-4, 5, size=n_num)
        den[0] = den[0] or 1.0
        if rng.random() < 0.2:  # leading zeros: scipy trims them from both
            den = np.r_[0.0, den]
            num = np.r_[0.0, 1e-15, num] if n_num < n_den else num
        period_s = float(10.0 ** rng.uniform(-4, -1))
        assert_same(tustin_ss(num, den, period_s), scipy_tustin_ss(num, den, period_s))


def test_an_improper_filter_is_refused_as_scipy_refuses_it():
    with pytest.raises(ValueError, match="Improper"):
        tustin_ss(np.array([1.0, 2.0, 3.0]), np.array([1.0, 1.0]), 1e-3)
    with pytest.raises(ValueError, match="Improper"):
        signal.tf2ss([1.0, 2.0, 3.0], [1.0, 1.0])


def test_the_service_and_the_emulator_start_without_scipy_signal():
    """What `dedc-hil run` and `dedc-sim` import on their way to the first cycle: the CLI's
    parser (every subcommand registered), the daemon, the emulator, and a DE controller
    built from the paper's HIL scenario."""
    code = (
        "import sys\n"
        "from dedc_hil import cli, compose\n"
        "from dedc_hil.config import load_scenario\n"
        "from dedc_hil.resources import shipped\n"
        "import dedc_hil.runtime.daemon, dedc_hil.runtime.demo, sim_device.emulator\n"
        "cli.build_parser()\n"
        "compose.controller_params(load_scenario(shipped('scenarios/hil_fig9c.yaml')))\n"
        "sys.exit(' '.join(m for m in sys.modules if m.startswith('scipy.signal')) or 0)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
