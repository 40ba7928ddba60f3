"""Device URLs: the scheme registry, and the import graph of the device layer."""
import ast
import pathlib

import pytest

from politof_node.devices import registry
from politof_node.devices.errors import DeviceError, DeviceNotFound, LimitError
from politof_node.devices.registry import is_emulated, open_sensor, open_stage, schemes

PKG = pathlib.Path(__file__).resolve().parent.parent / "politof_node"


def test_every_backend_registers_its_scheme():
    assert schemes("stage") == ["serial", "sim"] and schemes("sensor") == ["sim", "usb"]
    assert is_emulated("stage", "sim://stage") and is_emulated("sensor", "SIM://sensor")
    assert not is_emulated("stage", "serial:///dev/ttyUSB0")
    assert not is_emulated("sensor", "usb://1209:0001")


def test_unknown_schemes_and_bad_parameters_are_one_named_error():
    with pytest.raises(DeviceNotFound, match=r"sensor tcp://camera: .*sim://, usb://") as e:
        open_sensor("tcp://camera")
    assert (e.value.device, e.value.url) == ("sensor", "tcp://camera")
    with pytest.raises(DeviceNotFound, match=r"^stage usb://stage: .*serial://, sim://"):
        open_stage("usb://stage")
    with pytest.raises(LimitError, match="^sensor usb://1209:0001[?]x=1: .*unknown"):
        open_sensor("usb://1209:0001?x=1")
    with pytest.raises(LimitError, match=r"^stage sim://stage\?velocity_deg_s=25: "):
        open_stage("sim://stage?velocity_deg_s=25")
    with pytest.raises(ValueError, match="not a device URL"):
        open_stage("/dev/ttyUSB0")
    with pytest.raises(DeviceNotFound, match="^stage usb://x: "):
        registry.open_device("stage", "usb://x")
    with pytest.raises(ValueError, match="device kind 'laser'"):
        registry.open_device("laser", "sim://x")


def test_a_new_transport_is_one_register_call(monkeypatch):
    got = []

    def opener(url, location, query, config, **options):
        got.append((url, location, query, config, options))
        raise DeviceNotFound("nothing on the loop")

    monkeypatch.setattr(registry, "_BACKENDS", dict(registry._BACKENDS))
    registry.register("sensor", {"loop": opener})
    with pytest.raises(DeviceNotFound, match="^sensor loop://x/y[?]a=1: nothing") as e:
        open_sensor("loop://x/y?a=1", None, retries=2)
    assert got == [("loop://x/y?a=1", "x/y", {"a": "1"}, None, {"retries": 2})]
    assert isinstance(e.value, DeviceError) and not is_emulated("sensor", "loop://x")
    with pytest.raises(ValueError, match="kind"):
        registry.register("laser", {"loop": opener})


def test_the_error_of_the_innermost_device_is_kept():
    e = DeviceError("boom", device="stage").named("sensor", "sim://x")
    assert (e.device, e.url, str(e)) == ("stage", "sim://x", "stage sim://x: boom")
    assert str(DeviceError("plain")) == "plain"


def _imports(path: pathlib.Path):
    """(module-level, inside-function) politof_node modules imported by ``path``."""
    mod = ".".join(path.relative_to(PKG.parent).with_suffix("").parts)
    if path.name == "__init__.py":
        mod = mod.rsplit(".", 1)[0]
    package = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
    tree = ast.parse(path.read_text())
    top, inner = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            names = [name] + [f"{name}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        (top if node.col_offset == 0 else inner).update(
            n for n in names if n.startswith("politof_node"))
    return mod, top, inner


def test_the_device_layer_imports_no_ros_no_cli_and_has_no_cycle():
    files = sorted((PKG / "devices").rglob("*.py"))
    modules = {".".join(f.relative_to(PKG.parent).with_suffix("").parts).replace(".__init__", "")
               for f in files}
    graph = {}
    for f in files:
        mod, top, inner = _imports(f)
        bad = [m for m in top | inner
               if m.startswith(("politof_node.ros", "politof_node.cli"))]
        assert not bad, f"{mod} imports {bad}"
        graph[mod] = {m for m in top if m in modules and m != mod}
        if f.name != "commands.py":          # the CLI commands import the drivers lazily
            assert not inner, f"{mod} imports inside functions: {sorted(inner)}"
    # depth-first search for a cycle among the device modules' module-level imports
    state = {}

    def visit(m, path):
        state[m] = 1
        for n in graph.get(m, ()):
            if state.get(n) == 1:
                pytest.fail("import cycle: " + " -> ".join(path + [m, n]))
            if n not in state:
                visit(n, path + [m])
        state[m] = 2

    for m in graph:
        if m not in state:
            visit(m, [])
    assert "politof_node.devices.registry" in graph["politof_node.devices.rig"]


def test_the_cli_reports_a_bad_device_url_as_one_named_error(capsys):
    from politof_node.cli import main as politof
    assert politof(["stage", "status", "--stage", "tcp://x"]) == 2
    err = capsys.readouterr().err
    assert "DeviceNotFound: stage tcp://x: no stage transport for scheme 'tcp'" in err
    assert politof(["devices"]) == 0
    assert "sim://stage?world=cli" in capsys.readouterr().out
