"""DE controller design by affine parameterisation (PAPER.md Section IV).

- ``polynomials``: roots, factoring into desirable/undesirable parts, tolerances, DesignError;
- ``plants``: G = G1 G2 as rational functions, the link family, a linearised loaded link;
- ``diophantine``: eqs. (19)-(20), minimal-degree solution;
- ``synthesis``: the design request, C(s) by eq. (21), ``DEDesign``;
- ``theorem1``: Theorem 1 (i)-(iii) and Remark 4.1 for any C;
- ``sensitivities``: eqs. (9)-(12), peaks, gain and phase margins, shaping error (23);
- ``discrete``: the loop at a cycle rate (Tustin C, ZOH G) and the slowest stable rate.
"""

from dedc_hil.control.design.diophantine import solve_diophantine
from dedc_hil.control.design.discrete import (
    DiscreteCheck,
    SlowestStableRate,
    discrete_check,
    slowest_stable_rate,
)
from dedc_hil.control.design.plants import (
    G_M_S2,
    Plant,
    Rational,
    linearised_link,
    link_model,
    link_plant,
)
from dedc_hil.control.design.polynomials import (
    AXIS_REL_TOL,
    COINCIDE_REL_TOL,
    IDENTITY_REL_TOL,
    MATCH_REL_TOL,
    DesignError,
    region_text,
)
from dedc_hil.control.design.sensitivities import Margins, Response, loop_margins, responses
from dedc_hil.control.design.synthesis import (
    PAPER_EQ29_CANCEL,
    PAPER_EQ29_CHAR_POLY,
    PAPER_EQ29_POLES_ROUNDED,
    TABLE_I_B_NMS_PER_RAD,
    TABLE_I_J_KGM2,
    TABLE_I_K_NM_PER_A,
    DEDesign,
    design_de,
    design_de_controller,
    design_link_de,
    paper_eq29_design,
)
from dedc_hil.control.design.theorem1 import Check, theorem1_checks

__all__ = [
    "AXIS_REL_TOL",
    "COINCIDE_REL_TOL",
    "G_M_S2",
    "IDENTITY_REL_TOL",
    "MATCH_REL_TOL",
    "PAPER_EQ29_CANCEL",
    "PAPER_EQ29_CHAR_POLY",
    "PAPER_EQ29_POLES_ROUNDED",
    "TABLE_I_B_NMS_PER_RAD",
    "TABLE_I_J_KGM2",
    "TABLE_I_K_NM_PER_A",
    "Check",
    "DEDesign",
    "DesignError",
    "DiscreteCheck",
    "Margins",
    "Plant",
    "Rational",
    "Response",
    "SlowestStableRate",
    "design_de",
    "design_de_controller",
    "design_link_de",
    "discrete_check",
    "link_model",
    "link_plant",
    "linearised_link",
    "loop_margins",
    "paper_eq29_design",
    "region_text",
    "responses",
    "slowest_stable_rate",
    "solve_diophantine",
    "theorem1_checks",
]
