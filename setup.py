"""Only what pyproject.toml cannot say: the top-level config/ folder is installed as the package
``dedc_hil_config`` (package-dir), next to the packages found by name. A find directive and an
extra mapped package cannot be combined in pyproject.toml, so both live here."""

from setuptools import find_packages, setup

setup(
    packages=[*find_packages(include=["dedc_hil*", "sim_device*"]), "dedc_hil_config"],
    package_dir={"dedc_hil_config": "config"},
)
