"""The launch files as roslaunch reads them (``--dump-params``, no master needed): the default
method follows the hardware argument, and every processing-node parameter in the YAML is one
the node knows."""
import dataclasses
import subprocess
from pathlib import Path

import yaml

from politof_node.ros.processing_node import ProcessingNodeConfig

LAUNCH = Path(__file__).resolve().parents[2] / "launch"


def dump(launch, *args):
    out = subprocess.run(["roslaunch", "--dump-params", str(LAUNCH / launch), *args],
                         capture_output=True, text=True, check=True).stdout
    return yaml.safe_load(out)


def test_default_method_follows_the_hardware_argument():
    assert dump("politof.launch")["/camera/processing/method"] == "polarimetric"
    assert dump("politof.launch", "sim:=false")["/camera/processing/method"] == "robust"
    assert dump("politof.launch", "sim:=false", "method:=cross")[
        "/camera/processing/method"] == "cross"


def test_processing_yaml_keys_are_node_parameters():
    params = dump("politof.launch")
    known = {f.name for f in dataclasses.fields(ProcessingNodeConfig)}
    ours = {k.rsplit("/", 1)[1] for k in params if k.startswith("/camera/processing/")}
    assert ours and ours <= known, ours - known
    assert params["/camera/processing/state_lag_s"] == 1.0


def _respawn(launch, *args):
    """{node name: (respawn, respawn_delay)} as roslaunch builds the launch."""
    from roslaunch.config import ROSLaunchConfig
    from roslaunch.xmlloader import XmlLoader
    cfg = ROSLaunchConfig()
    XmlLoader().load(str(LAUNCH / launch), cfg, argv=["roslaunch", *args], verbose=False)
    return {n.name: (n.respawn, n.respawn_delay) for n in cfg.nodes}


def test_a_new_launch_clears_the_values_tuned_live():
    from roslaunch.config import ROSLaunchConfig
    from roslaunch.xmlloader import XmlLoader
    cfg = ROSLaunchConfig()
    XmlLoader().load(str(LAUNCH / "politof.launch"), cfg, argv=["roslaunch"], verbose=False)
    assert "/camera/processing/" in cfg.clear_params


def test_respawn_default_follows_the_hardware_argument():
    assert _respawn("politof.launch") == {"driver": (False, 1.0), "processing": (False, 1.0),
                                         "cloud": (False, 1.0)}
    assert _respawn("politof.launch", "sim:=false") == {
        "driver": (False, 1.0), "processing": (True, 1.0), "cloud": (True, 1.0)}
    assert _respawn("politof.launch", "sim:=false", "respawn:=false",
                    "respawn_driver:=true", "respawn_delay:=3") == {
        "driver": (True, 3.0), "processing": (False, 3.0), "cloud": (False, 3.0)}


def test_sim_launch_forwards_respawn():
    assert _respawn("sim.launch") == {"driver": (False, 1.0), "processing": (False, 1.0),
                                     "cloud": (False, 1.0)}
    on = _respawn("sim.launch", "respawn:=true")
    assert on == {"driver": (False, 1.0), "processing": (True, 1.0), "cloud": (True, 1.0)}
    assert _respawn("sim.launch", "respawn_driver:=true")["driver"] == (True, 1.0)
