"""The package's import graph, read from the source with ast: no cycle, a core that stands
alone, and rospy only under politof_node.ros.

Every import statement counts, at module level and inside functions (a function-level import
is a dependency all the same, only a later one). Importing ``a.b.c`` also runs the
``__init__`` of ``a.b`` (unless the importing module lives inside it already), so that is an
edge too.
"""
from __future__ import annotations

import ast
from pathlib import Path
from typing import Dict, List, Optional, Set

import pytest

PKG = "politof_node"
ROOT = Path(__file__).resolve().parents[1] / PKG

#: the core: everything the estimator needs to turn a capture into depth
CORE = ("estimator", "methods", "geometry", "units", "capture", "config", "phasor", "kernels")
#: what the core must never reach, directly or through anything it imports: the simulator, the
#: devices, ROS, the calibration procedures, the scoring and the command line with its
#: offline tools
NOT_FROM_CORE = ("sim", "devices", "ros", "calibration", "evaluate", "cli")
#: what the simulator must never reach: it makes captures, it does not process them
NOT_FROM_SIM = ("estimator", "methods", "baselines", "robust", "evaluate", "calibration",
                "devices", "ros", "cli")
#: ROS Python modules: only politof_node.ros.* may import them
ROS_MODULES = ("rospy", "rosbag", "roslaunch", "rosgraph", "rostopic", "rosnode", "rosservice",
               "rosparam", "genpy", "genmsg", "std_msgs", "sensor_msgs", "geometry_msgs",
               "diagnostic_msgs", "diagnostic_updater", "tf2_ros", "tf2_msgs", "tf",
               "dynamic_reconfigure", "message_filters", "actionlib", "cv_bridge", "rospkg",
               "roslib", "catkin", f"{PKG}.msg", f"{PKG}.srv")
#: the package's generated message and service modules (in the catkin devel space)
GENERATED = (f"{PKG}.msg", f"{PKG}.srv")


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def package_of(name: str, path: Path) -> str:
    """The package a module's relative imports start from."""
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def read_modules(root: Path) -> Dict[str, Path]:
    return {module_name(p, root): p for p in sorted(root.rglob("*.py"))}


def imported_names(name: str, path: Path):
    """(absolute module names, line) of every import statement in a module; for ``from X
    import y`` both ``X.y`` (a submodule, when it is one) and ``X``."""
    tree = ast.parse(path.read_text(), str(path))
    pkg = package_of(name, path)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                if node.level > 1:
                    base = base[: -(node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            yield mod, node.lineno
            for a in node.names:
                yield f"{mod}.{a.name}", node.lineno


def resolve(target: str, modules: Dict[str, Path]) -> Optional[str]:
    """The package module ``target`` names (an attribute import names its module)."""
    parts = target.split(".")
    while parts and ".".join(parts) not in modules:
        parts.pop()
    return ".".join(parts) if parts else None


def ancestors(name: str) -> List[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def build_graph(root: Path = ROOT):
    """``{module: {imported module: first line}}`` over the package in ``root``, and the
    external top-level names each module imports ``{module: {name: line}}``."""
    modules = read_modules(root)
    graph: Dict[str, Dict[str, int]] = {m: {} for m in modules}
    external: Dict[str, Dict[str, int]] = {m: {} for m in modules}
    for m, path in modules.items():
        own = set(ancestors(m)) | {m}
        for target, line in imported_names(m, path):
            if target.split(".")[0] != PKG:
                external[m].setdefault(target.split(".")[0], line)
                continue
            generated = [g for g in GENERATED if target == g or target.startswith(g + ".")]
            if generated:
                external[m].setdefault(generated[0], line)
                continue
            t = resolve(target, modules)
            if t is None:
                continue
            for dep in ancestors(t) + [t]:
                if dep not in own:
                    graph[m].setdefault(dep, line)
    return graph, external


def find_cycle(graph: Dict[str, Dict[str, int]]) -> Optional[List[str]]:
    """One import cycle (the modules in order, the first repeated at the end) or None."""
    state: Dict[str, int] = {}
    stack: List[str] = []

    def visit(m: str) -> Optional[List[str]]:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                return stack[stack.index(d):] + [d]
            if d not in state:
                found = visit(d)
                if found:
                    return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def reachable(graph: Dict[str, Dict[str, int]], start: Set[str]) -> Dict[str, List[str]]:
    """Every module reachable from ``start``, with one import path to it."""
    paths = {m: [m] for m in start}
    todo = sorted(start)
    while todo:
        m = todo.pop()
        for d in sorted(graph[m]):
            if d not in paths:
                paths[d] = paths[m] + [d]
                todo.append(d)
    return paths


def in_part(module: str, part: str) -> bool:
    full = f"{PKG}.{part}"
    return module == full or module.startswith(full + ".")


def describe(graph, chain: List[str]) -> str:
    return " -> ".join(f"{a} (line {graph[a][b]})" for a, b in zip(chain, chain[1:])) \
        + f" -> {chain[-1]}"


@pytest.fixture(scope="module")
def graph():
    return build_graph()[0]


def test_the_reader_sees_every_kind_of_import(tmp_path):
    # a throwaway package: module-level, function-level, relative and attribute imports
    pkg = tmp_path / PKG
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from .sub.b import g\n    return g\n")
    (pkg / "sub" / "__init__.py").write_text("from . import b\n")
    (pkg / "sub" / "b.py").write_text("from ..a import f\ndef g():\n    import politof_node.c\n")
    (pkg / "c.py").write_text("import numpy\nfrom politof_node.msg import PolarTaps\n")
    g, ext = build_graph(pkg)
    assert g[f"{PKG}.a"] == {f"{PKG}.sub": 2, f"{PKG}.sub.b": 2}
    assert g[f"{PKG}.sub.b"] == {f"{PKG}.a": 1, f"{PKG}.c": 3}
    assert g[f"{PKG}.sub"] == {f"{PKG}.sub.b": 1}
    assert ext[f"{PKG}.c"] == {"numpy": 1, f"{PKG}.msg": 2}
    cyc = find_cycle(g)
    assert cyc is not None and cyc[0] == cyc[-1] and f"{PKG}.a" in cyc


def test_no_import_cycle(graph):
    cyc = find_cycle(graph)
    assert cyc is None, f"import cycle of {len(cyc) - 1} modules: {describe(graph, cyc)}"


def reached(graph, parts, forbidden) -> List[str]:
    """Import paths from the modules of ``parts`` to any module of ``forbidden``."""
    start = {m for m in graph if any(in_part(m, p) for p in parts)}
    assert start, f"no modules of {parts} found"
    paths = reachable(graph, start)
    return [describe(graph, paths[m]) for m in sorted(paths)
            if any(in_part(m, p) for p in forbidden)]


def test_the_reach_is_followed_through_every_module(tmp_path):
    pkg = tmp_path / PKG
    pkg.mkdir()
    for name, text in (("__init__", ""), ("units", "from . import capture\n"),
                       ("capture", "def f():\n    from .sim import world\n"),
                       ("sim", "")):
        (pkg / f"{name}.py").write_text(text)
    g, _ = build_graph(pkg)
    assert reached(g, ("units",), ("sim",)) == [
        f"{PKG}.units (line 1) -> {PKG}.capture (line 2) -> {PKG}.sim"]
    assert reached(g, ("sim",), ("units",)) == []


def test_the_core_stands_alone(graph):
    bad = reached(graph, CORE, NOT_FROM_CORE)
    assert not bad, "the core reaches " + "; ".join(bad)


def test_the_simulator_does_not_process(graph):
    bad = reached(graph, ("sim",), NOT_FROM_SIM)
    assert not bad, "the simulator reaches " + "; ".join(bad)


def test_only_ros_imports_ros():
    _, external = build_graph()
    bad = [f"{m} imports {name} (line {line})" for m, names in sorted(external.items())
           for name, line in sorted(names.items())
           if name in ROS_MODULES and not in_part(m, "ros")]
    assert not bad, "; ".join(bad)
