"""The daemon config's `buses:` list: the one-bus form as a one-element list, the split into
one single-bus config per bus, and the profile names per link over all buses."""

from __future__ import annotations

from pathlib import Path

import pytest

from dedc_hil.config import ConfigError
from dedc_hil.runtime.check import node_profile_names
from dedc_hil.runtime.daemon_config import bus_configs, config_from_mapping, load_config
from dedc_hil.runtime.runplan import check_setup
from tests.integration.test_daemon_support import REPO, hil_scenario

SIX = REPO / "config" / "scenarios" / "hil_6arms_2buses.yaml"


def test_the_one_bus_form_is_its_own_only_bus():
    cfg = load_config(REPO / "config" / "dedc-hil.yaml")
    assert cfg.buses is None
    assert bus_configs(cfg) == (cfg,)
    assert cfg.n_drives == 3 and cfg.nodes_key() == "drives.node_ids"


def test_each_bus_becomes_a_one_bus_config_with_its_nodes_and_settings():
    cfg = config_from_mapping(
        {
            "drives": {"profile": "cst_default", "heartbeat_ms": 77},
            "buses": [
                {"channel": "can0", "node_ids": [1, 2], "bitrate": 500000},
                {"channel": "can1", "node_ids": [1, 2, 3, 4], "recover_timeout_s": 0},
            ],
        }
    )
    a, b = bus_configs(cfg)
    assert (a.bus.channel, a.bus.bitrate, a.drives.node_ids) == ("can0", 500000, (1, 2))
    assert (b.bus.channel, b.bus.recover_timeout_s, b.drives.node_ids) == ("can1", 0, (1, 2, 3, 4))
    assert a.drives.heartbeat_ms == b.drives.heartbeat_ms == 77  # drives: is shared
    assert a.buses is None and b.buses is None
    assert cfg.n_drives == 6 and cfg.nodes_key() == "buses"


def test_profiles_per_link_come_from_the_bus_else_drives_else_the_scenario():
    scenario = hil_scenario(path=SIX)
    cfg = config_from_mapping(
        {
            "buses": [
                {"channel": "a", "node_ids": [1, 2, 3]},
                {"channel": "b", "node_ids": [1, 2, 3], "profile": "geared_velocity"},
            ]
        },
        REPO / "config",
    )
    names = node_profile_names(cfg, scenario)
    assert len(names) == 6
    assert names[:3] == ("cst_default",) * 3  # the scenario's drive section names none
    assert all(Path(n).stem == "geared_velocity" for n in names[3:])  # config/drives/'s file


@pytest.mark.parametrize(
    ("data", "line"),
    [
        (
            {"buses": [{"channel": "a"}, {"channel": "b", "node_ids": [1, 1, 2]}]},
            "buses[1].node_ids: must be distinct, got [1, 1, 2]",
        ),
        (
            {"master": {"node_id": 3}, "buses": [{"channel": "a"}, {"channel": "b"}]},
            "master.node_id: 3 is one of buses[0].node_ids",
        ),
        (
            {"drives": {"profile": ["x", "y", "z"]}, "buses": [{"channel": "a"}]},
            "drives.profile: a list per node goes in each bus's buses[i].profile",
        ),
        # 5 Mbit/s passed, and made the bus-load check pass for frames no CAN bus carries
        (
            {"bus": {"bitrate": 5_000_000}},
            "bus.bitrate: must be <= 1000000, got 5000000 (classical CAN, and CAN FD's "
            "arbitration phase, run at 1 Mbit/s at most: ISO 11898-1)",
        ),
        (
            {"buses": [{"channel": "a"}, {"channel": "b", "bitrate": 1_000_001}]},
            "buses[1].bitrate: must be <= 1000000, got 1000001 (classical CAN",
        ),
    ],
)
def test_bad_bus_lists_are_one_line(data, line):
    with pytest.raises(ConfigError) as err:
        config_from_mapping(data)
    assert line in str(err.value)


def test_command_line_channel_is_refused_with_buses(tmp_path):
    from dedc_hil.runtime.runplan import prepare

    cfg = config_from_mapping({"buses": [{"channel": "a"}, {"channel": "b"}]}, REPO / "config")
    with pytest.raises(ConfigError, match="--channel: cfg has buses:"):
        prepare(cfg, scenario=hil_scenario(path=SIX), channel="vcan0", config_where="cfg")
    _, result = check_setup(cfg, hil_scenario(path=SIX), "cfg")
    assert result.problems == ()
