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
    """mpc imports neither loop nor experiment; loop does not import experiment."""
    assert _imports("controller/mpc", r"controller\.(loop|experiment)") == []
    assert _imports("controller/loop", r"controller\.experiment") == []


@pytest.mark.parametrize("package", ["datagen", "cslstm"])
def test_models_and_data_do_not_import_the_controller(package):
    assert _imports(package, "controller") == []
