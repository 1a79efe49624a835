"""Only what pyproject.toml cannot say: the top-level config/ folder is installed as the package
``dedc_hil_config`` (package-dir), next to the packages found by name. A find directive and an
extra mapped package cannot be combined in pyproject.toml, so both live here. Its data folders
are packages of their own (with their data in pyproject.toml): setuptools treats a folder a
package could import from as a package, and warns that it would be left out otherwise."""

from setuptools import find_packages, setup

CONFIG_DATA_FOLDERS = ("drives", "scenarios", "sweeps")

setup(
    packages=[
        *find_packages(include=["dedc_hil*", "sim_device*"]),
        "dedc_hil_config",
        *(f"dedc_hil_config.{folder}" for folder in CONFIG_DATA_FOLDERS),
    ],
    package_dir={"dedc_hil_config": "config"},
)
