"""YAML -> frozen, validated dataclasses; one clear error per bad field.

`loader`: the one loader every YAML file of the project goes through (YAML 1.2 floats, one
line naming file, field and problem), and what every room shares (`ExitCode`, `to_plain`);
`scenario`: the scenario's schema, composed of the parts its readers take. The names of both
are importable from here, as `dedc_hil.config` always had them.
"""

from dedc_hil.config.loader import (  # noqa: F401
    MAX_DEPTH,
    ConfigError,
    ExitCode,
    YamlLoader,
    describe,
    from_mapping,
    load,
    parse_yaml,
    part,
    read_yaml,
    rule,
    to_plain,
)
from dedc_hil.config.scenario import (  # noqa: F401
    CONTROLLER,
    EXCITATIONS,
    PLANT,
    Consensus,
    ControllerCfg,
    ControllerPart,
    Disturbance,
    DisturbanceEstimator,
    DriveUnits,
    ModelParams,
    OpenLoop,
    PdGains,
    PerLink,
    Plant,
    PlantLink,
    PlantPart,
    Scenario,
    Start,
    Trajectory,
    TransferFunction,
    load_controller_part,
    load_plant_part,
    load_scenario,
    per_link,
    scenario_yaml,
)
