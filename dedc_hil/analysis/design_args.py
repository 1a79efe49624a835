"""The command line of `dedc-hil design` (registered by dedc_hil.cli).

Only argparse here: the design itself (`design_cmd`, `dedc_hil.control.design`) needs
scipy.signal, which takes seconds to import on a slow machine, and every other command (the
service's `run` first) builds this parser too.
"""

from __future__ import annotations

import argparse
import re
import sys

from dedc_hil.config import ExitCode

PROG = "dedc-hil design"
DEFAULT_RATE_HZ = 1000.0
DEFAULT_MIN_RATE_HZ = 1.0


class UsageError(Exception):
    """A bad command line; reported as one line with exit code 2."""


def register(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "design",
        help="DE controller design by affine parameterisation (paper Section IV)",
        description=(
            "Design C(s) of the disturbance estimator for a plant G = G1 G2 by pole placement "
            "(Diophantine eqs. 19-20, C by eq. 21, Theorem 1, Remark 4.1). "
            "With no plant or design option: the paper's eq. (29)."
        ),
    )
    plant = parser.add_argument_group("plant G = G1 G2 (one of three forms)")
    plant.add_argument("--g1", help='G1 as NUM/DEN, highest power first, e.g. "0.0259/1"')
    plant.add_argument("--g2", help='G2 as NUM/DEN, e.g. "1/0.0004,0.001,-0.068"')
    plant.add_argument("--K", help="link family G = K/(s (J s + B)): torque constant, Nm/A")
    plant.add_argument("--J", help="link family: inertia, kg m^2 (Table I)")
    plant.add_argument("--B", help="link family: viscous friction, Nm s/rad (Table I)")
    plant.add_argument(
        "--linearise-at",
        metavar="Q0",
        help="a scenario link (mass on a lever) linearised at Q0 rad: "
        "G2 = 1/(J s^2 + B s - m g l sin Q0); needs --scenario",
    )
    plant.add_argument("--scenario", help="scenario YAML for --linearise-at")
    plant.add_argument("--link", help="1-based link of --scenario (default 1)")
    model = parser.add_argument_group("desired model G* (default: the scenario's, or G)")
    model.add_argument("--model-g1", help="G1* as NUM/DEN")
    model.add_argument("--model-g2", help="G2* as NUM/DEN")
    parser.add_argument(
        "--cancel",
        action="append",
        help="desirable pole(s) or zero(s) of G that C cancels, e.g. -2 (comma list or "
        "repeated), or 'desirable' for every desirable pole (the paper's A_d)",
    )
    parser.add_argument(
        "--integrator", action="store_true", help="put an integrator in A_c (C has a pole at 0)"
    )
    parser.add_argument(
        "--Ac", help='fixed factor A_c(s) of den C, e.g. "1,0" (times --integrator)'
    )
    wanted = parser.add_mutually_exclusive_group()
    wanted.add_argument(
        "--poles", help='wanted closed-loop poles, e.g. "-0.1253,-74.94+42.72j,-74.94-42.72j"'
    )
    wanted.add_argument(
        "--E",
        "--char-poly",
        dest="char_poly",
        help='wanted E(s), highest power first, e.g. "1,150,7459.2,932.4"',
    )
    parser.add_argument(
        "--margin",
        help="stability margin sigma >= 0: desirable roots have Re s < -sigma (default 0)",
    )
    parser.add_argument(
        "--rate", default=str(DEFAULT_RATE_HZ), help="cycle rate for the discrete check, Hz"
    )
    parser.add_argument(
        "--min-rate",
        default=str(DEFAULT_MIN_RATE_HZ),
        help="low bound of the slowest-stable-rate scan, Hz",
    )
    parser.add_argument(
        "--pd",
        metavar="KP,KD",
        help="the position loop's PD gains (A/rad, A s/rad): also check the loop a run closes, "
        "the PD with this DE inside it (default with --scenario: its controller.pd)",
    )
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.add_argument("--plot", metavar="FILE.png", help="Bode |S|, |T|, |C G|; shaping error")
    parser.add_argument(
        "--out", metavar="FILE.yaml", help="write the scenario's controller.de section"
    )
    parser.set_defaults(func=_run)
    # argparse takes "-0.1253,-74.94+42.72j" for an unknown option because only plain
    # numbers count as negative numbers; let anything starting "-<digit>" be a value.
    parser._negative_number_matcher = re.compile(r"^-\.?\d")
    # One line and exit 2 instead of usage + message, as every dedc-hil usage error.
    parser.error = _argparse_error
    return parser


def _run(args: argparse.Namespace) -> int:
    from dedc_hil.analysis import design_cmd

    return design_cmd.run(args)


def _argparse_error(message: str):
    sys.exit(fail(message))


def fail(*problems: str) -> int:
    for problem in problems:
        print(f"{PROG}: {problem}", file=sys.stderr)
    return ExitCode.USAGE
