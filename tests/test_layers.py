"""The layers of docs/architecture.md, as the import-linter contracts in pyproject.toml.

The first test checks the tree as it is; the others plant one wrong-way import in a copy of
the package and check that the same contracts then fail, naming the planted module, so the
contracts cannot pass by checking nothing.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def lint_imports(cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).parent / "lint-imports"
    command = [str(exe)] if exe.exists() else [shutil.which("lint-imports") or "lint-imports"]
    return subprocess.run([*command, "--no-cache", "--no-logo"], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def test_the_tree_keeps_its_layers():
    proc = lint_imports(ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert " broken" in proc.stdout and "0 broken" in proc.stdout, proc.stdout


def _contract_names() -> dict[str, str]:
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    return {c["id"]: c["name"] for c in config["contracts"]}


CONTRACTS = _contract_names()

PLANTED = {
    # physics is below the device: it must not know about it
    "physics-imports-device": ("vinjector/physics/_planted.py",
                               "from vinjector.device import Device\n", "layers"),
    # the wire contract and the bus are independent of each other
    "wire-imports-bus": ("vinjector/wire/_planted.py",
                         "import vinjector.bus\n", "layers"),
    # the log takes the device's contract, never its internals
    "log-imports-device-internals": ("vinjector/log/_planted.py",
                                     "from vinjector.device.device import Device\n",
                                     "device-contract"),
    # a solver imports the contract; the contract does not import a solver
    "solver-cycle": ("vinjector/physics/solvers/base.py",
                     "from vinjector.physics.solvers import fast\n", "acyclic"),
}


@pytest.fixture(scope="module")
def package_copy(tmp_path_factory) -> Path:
    """The package's sources and pyproject.toml, copied (the contracts read the copy when
    it comes first on the path)."""
    root = tmp_path_factory.mktemp("layers")
    shutil.copytree(ROOT / "vinjector", root / "vinjector",
                    ignore=shutil.ignore_patterns("__pycache__", "*.dbc", "data"))
    shutil.copy(ROOT / "pyproject.toml", root / "pyproject.toml")
    return root


@pytest.mark.parametrize("case", sorted(PLANTED))
def test_a_wrong_way_import_breaks_the_contract(package_copy: Path, case: str):
    path, source, contract = PLANTED[case]
    planted = package_copy / path
    env = dict(os.environ, PYTHONPATH=str(package_copy))
    if case == "solver-cycle":
        # base.py is the solvers' contract: make it import a solver, as it used to
        planted = package_copy / "vinjector/physics/solvers/base.py"
        original = planted.read_text()
        planted.write_text(original + "\n\ndef _planted():\n    " + source)
        module = "vinjector.physics.solvers.base"
    else:
        original = None
        planted.write_text(source)
        module = path[:-3].replace("/", ".")
    try:
        proc = lint_imports(package_copy, env)
    finally:
        if original is None:
            planted.unlink()
        else:
            planted.write_text(original)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1, out
    assert f"{CONTRACTS[contract]} BROKEN" in out, out
    if case == "solver-cycle":  # acyclic_siblings names the siblings of the cycle
        assert "No cycles are allowed in vinjector.physics.solvers" in out, out
        assert ".base -> .fast" in out or ".fast -> .base" in out, out
    else:
        assert f"{module} -> " in out, out


def test_the_copy_alone_keeps_its_layers(package_copy: Path):
    """The copy the planted cases use passes without a plant (so the plant is what breaks)."""
    proc = lint_imports(package_copy, dict(os.environ, PYTHONPATH=str(package_copy)))
    assert proc.returncode == 0, proc.stdout + proc.stderr
