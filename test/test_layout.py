"""The package layout (README, "How it is built"): nothing imports upward, and the pure cores
never reach rclpy, not even through another of our modules."""
import ast
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parent.parent
# bottom to top; a package may import its own modules and those of lower layers only
LAYERS = (
    ("fleet_core", "fleet_cli"),
    ("uav_msgs_py",),
    ("uav_agent", "exit_allocator", "fleet_sim"),
    ("fleet_viz", "fleet_record", "fleet_results"),
    ("fleet_launch", "fleet_inspect"),
)
LAYER = {pkg: k for k, pkgs in enumerate(LAYERS) for pkg in pkgs}
# modules that make no ROS 2 graph: tested directly, reused anywhere (message classes are
# plain data and allowed; rclpy is not)
PURE = ["fleet_core", "fleet_cli", "fleet_results", "fleet_viz.markers", "fleet_record.bag",
        "fleet_inspect.fmt", "uav_agent.costs", "uav_agent.weighting", "uav_agent.mpc", "uav_agent.lawnmower",
        "uav_agent.core", "uav_agent.cost_to_go", "exit_allocator.assignment", "fleet_sim.world",
        "fleet_sim.scenario", "fleet_sim.records", "uav_msgs_py.codec", "uav_msgs_py.cdr", "uav_msgs_py.topics",
        "uav_msgs_py.types", "fleet_launch.mission_args", "fleet_launch.progress"]


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in LAYER:
        for f in sorted((ROOT / pkg).glob("*.py")):
            out[pkg if f.stem == "__init__" else f"{pkg}.{f.stem}"] = f
    return out


def _imports(name: str, path: Path) -> set[str]:
    """Every module ``name`` imports, at any depth of the file (lazy imports too), absolute."""
    pkg = name.split(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = f"{pkg}.{base}" if base else pkg
            found.add(base)
            found.update(f"{base}.{a.name}" for a in node.names)
    return found


MODULES = _modules()
GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def test_every_package_is_in_a_layer_and_the_packaging_lists_them_all():
    on_disk = {p.parent.name for p in ROOT.glob("*/__init__.py")}
    assert on_disk == set(LAYER)
    text = (ROOT / "pyproject.toml").read_text()
    assert all(f'"{pkg}"' in text for pkg in LAYER)


def test_nothing_imports_upward_or_sideways():
    wrong = []
    for name, imported in GRAPH.items():
        me = name.split(".")[0]
        for target in imported:
            other = target.split(".")[0]
            if other in LAYER and other != me and LAYER[other] >= LAYER[me]:
                wrong.append(f"{name} -> {target}")
    assert not wrong, wrong


def test_the_pure_modules_never_reach_rclpy():
    def reaches(name: str, seen: set) -> list[str] | None:
        if name in seen:
            return None
        seen.add(name)
        for target in sorted(GRAPH.get(name, ())):
            if target == "rclpy" or target.startswith("rclpy."):
                return [name, target]
            nxt = target if target in MODULES else ".".join(target.split(".")[:-1])
            if nxt in MODULES:
                path = reaches(nxt, seen)
                if path:
                    return [name, *path]
        return None

    pure = [m for m in MODULES if any(m == p or m.startswith(p + ".") for p in PURE)]
    assert len(pure) > 25
    chains = {m: reaches(m, set()) for m in pure}
    assert not {m: c for m, c in chains.items() if c}, "pure module imports rclpy"
