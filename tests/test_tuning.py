"""politof_node.ros.tuning: the checks of a live change, and cfg/Processing.cfg (the
dynamic_reconfigure parameters) agreeing with them and with the Settings defaults."""
import importlib

import pytest

from politof_node.config import ConfigError, Settings
from politof_node.ros import tuning


def test_current_lists_every_tunable_parameter():
    cur = tuning.current("robust", Settings(max_depth_m=1.2))
    assert tuple(cur) == tuning.TUNABLE
    assert cur["method"] == "robust" and cur["max_depth_m"] == 1.2


def test_a_valid_change_gives_new_settings_and_keeps_the_rest():
    st = Settings(phase_model="exact")
    m, new = tuning.tuned("polarimetric", st, {"method": "cross", "max_depth_m": 1.0,
                                               "backscatter_smoothing_px": 5.0,
                                               "groups": {"ignored": True}})
    assert m == "cross"
    assert (new.max_depth_m, new.backscatter_smoothing_px) == (1.0, 5)
    assert isinstance(new.backscatter_smoothing_px, int)
    assert new.phase_model == "exact" and st.max_depth_m == 1.8     # the input is unchanged


@pytest.mark.parametrize("request_, word", [
    ({"min_depth_m": 1.0, "max_depth_m": 0.5}, "min_depth_m"),
    ({"max_depth_m": 0.01}, "min_depth_m"),                # below the kept min 0.05
    ({"backscatter_smoothing_px": 2.5}, "backscatter_smoothing_px"),
    ({"backscatter_smoothing_px": -1}, "backscatter_smoothing_px"),
    ({"confidence_tolerance_m": 0.0}, "confidence_tolerance_m"),
    ({"min_amplitude_dn": -1.0}, "min_amplitude_dn"),
    ({"min_amplitude_dn": float("nan")}, "min_amplitude_dn"),
    ({"method": "  "}, "method"),
    ({"min_confidence": 1.5}, "min_confidence"),
    ({"min_confidence": -0.1}, "min_confidence"),
    ({"min_confidence": float("nan")}, "min_confidence"),
])
def test_bad_changes_are_refused_by_name(request_, word):
    with pytest.raises(ConfigError, match=word):
        tuning.tuned("polarimetric", Settings(), request_)


def test_parameter_server_values_are_coerced_or_refused():
    assert tuning.coerce("max_depth_m", 2) == 2.0 and isinstance(tuning.coerce("max_depth_m", 2),
                                                                float)
    assert tuning.coerce("backscatter_smoothing_px", 4.0) == 4
    assert tuning.coerce("method", "cross") == "cross"
    for name, bad in (("max_depth_m", "far"), ("max_depth_m", True),
                      ("backscatter_smoothing_px", 2.5), ("method", 3), ("min_depth_m", None)):
        with pytest.raises(ConfigError, match=name):
            tuning.coerce(name, bad)
    assert set(tuning.TYPES) == set(tuning.TUNABLE)


def test_cfg_parameters_match_the_tunable_names_and_defaults():
    import politof_node.ros  # noqa: F401  (the devel space's politof_node on the path)
    try:
        cfg = importlib.import_module("politof_node.cfg.ProcessingConfig")
    except ImportError as e:
        pytest.fail(f"cfg/Processing.cfg not generated (tools/setup.sh builds it): {e}")
    names = [p["name"] for p in cfg.config_description["parameters"]]
    assert tuple(names) == tuning.TUNABLE
    st = Settings()
    assert cfg.defaults == tuning.current("polarimetric", st)
    assert cfg.min["min_depth_m"] == 0.0 and cfg.min["confidence_tolerance_m"] > 0
    kinds = {"str": str, "int": int, "double": float}
    assert {p["name"]: kinds[p["type"]] for p in cfg.config_description["parameters"]} == \
        tuning.TYPES
