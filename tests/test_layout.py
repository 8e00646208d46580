"""The package layout's one-way dependencies: controller -> cslstm -> datagen, and inside controller
experiment -> loop -> mpc, with the MPC maths free of SUMO, Hydra, pandas and plotting."""

import json
import re
import subprocess
import sys

import pytest
from conftest import ROOT

MPC_FORBIDDEN = ("libsumo", "traci", "hydra", "omegaconf", "pandas", "matplotlib")
MPC_MODULES = {"vehicle", "decision", "lp", "control", "codegen"}


def _imports(package_dir, names: str) -> list[str]:
    """``file:line: text`` of every import of a module in ``names`` (a regex) under ``package_dir``."""
    pattern = re.compile(rf"^\s*(from|import)\s+({names})(\.|\s|$)")
    hits = []
    for path in sorted((ROOT / package_dir).rglob("*.py")):
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if pattern.match(line):
                hits.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
    return hits


def test_mpc_imports_no_simulation_config_or_plotting_library():
    """Every module of controller/mpc, imported in a fresh interpreter, loads none of MPC_FORBIDDEN."""
    code = (
        "import importlib, json, pkgutil, sys\n"
        "import controller.mpc as mpc\n"
        "names = [m.name for m in pkgutil.iter_modules(mpc.__path__)]\n"
        "for n in names:\n"
        "    importlib.import_module(f'controller.mpc.{n}')\n"
        "print(json.dumps({'modules': names, 'loaded': sorted(sys.modules)}))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert MPC_MODULES <= set(out["modules"]), out["modules"]
    bad = sorted({m.split(".")[0] for m in out["loaded"]} & set(MPC_FORBIDDEN))
    assert not bad, f"controller.mpc imports {bad}"


def test_controller_layers_import_one_way():
    """mpc imports neither loop, replay nor experiment; loop imports neither replay nor experiment; replay
    does not import experiment."""
    assert _imports("controller/mpc", r"controller\.(loop|replay|experiment)") == []
    assert _imports("controller/loop", r"controller\.(replay|experiment)") == []
    assert _imports("controller/replay", r"controller\.experiment") == []


@pytest.mark.parametrize("package", ["datagen", "cslstm"])
def test_models_and_data_do_not_import_the_controller(package):
    assert _imports(package, "controller") == []


def _package_imports(package: str) -> dict[str, set[str]]:
    """``{module: modules of the same package it imports}`` for every module under ``package`` (a dotted
    name), counting every import statement, those under ``TYPE_CHECKING`` and inside functions too."""
    import ast

    root = ROOT / package.replace(".", "/")
    graph: dict[str, set[str]] = {}
    for path in sorted(root.glob("*.py")):
        name = f"{package}.{path.stem}"
        graph[name] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            graph[name] |= {
                t for t in targets if t.startswith(package + ".") and t.count(".") == package.count(".") + 1
            }
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str]:
    """One import cycle of ``graph`` (the modules around it), or [] when it has none."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(m: str) -> list[str]:
        state[m] = 1
        path.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                return path[path.index(n) :] + [n]
            if n not in state and (found := visit(n)):
                return found
        state[m] = 2
        path.pop()
        return []

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return []


def test_cycle_finder_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": set()}) == []


@pytest.mark.parametrize("package", ["controller.loop", "controller.replay", "controller.experiment", "controller.mpc"])
def test_no_import_cycle_inside_a_controller_package(package):
    """The SUMO side does not know its viewer, the driver not the SUMO side: one-way imports inside each
    package, ``TYPE_CHECKING`` imports included."""
    graph = _package_imports(package)
    assert len(graph) > 3
    assert _cycle(graph) == []
