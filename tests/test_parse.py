"""One boolean parser for every configuration source: URLs, rosparam, the simulator."""
import pytest

from politof_node.devices.urls import query_bool
from politof_node.parse import parse_bool
from politof_node.ros.params import config_from_mapping
from politof_node.config import ConfigError
from politof_node.sim import World


@pytest.mark.parametrize("text,value", [("1", True), ("TRUE", True), (" yes ", True),
                                        ("on", True), ("0", False), ("False", False),
                                        ("no", False), ("OFF", False)])
def test_the_words_of_every_source(text, value):
    assert parse_bool(text) is value
    assert query_bool({"k": text}, "k") is value


def test_non_text_by_truth_value_and_bad_text_refused():
    assert parse_bool(True) is True and parse_bool(0) is False
    for bad in ("maybe", "2", "tru"):
        with pytest.raises(ValueError, match="boolean"):
            parse_bool(bad)
        with pytest.raises(ValueError, match="k="):
            query_bool({"k": bad}, "k")
    assert query_bool({"k": ""}, "k") is True          # a bare ?k
    assert query_bool({}, "k", False) is False


def test_rosparam_and_simulator_use_it():
    from dataclasses import dataclass

    @dataclass
    class C:
        flag: bool = False

    assert config_from_mapping(C, {"flag": "Yes"}).flag is True
    assert config_from_mapping(C, {"flag": "off"}).flag is False
    with pytest.raises(ConfigError, match="flag"):
        config_from_mapping(C, {"flag": "maybe"})
    with pytest.raises(ValueError, match="boolean"):
        World.from_params(width=32, height=24, noise="perhaps")
