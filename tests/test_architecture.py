"""The package boundaries of docs/design.md: ``gps``, ``snn_policy`` and the env packages stand
alone, ``snnpc`` is the only package that joins them."""

import ast
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
OURS = {"quadrotor_gym", "avoiding_gym", "gps", "snn_policy", "snnpc"}
# What each package may import of the others, and which heavy clients it must not load.
ALLOWED = {"quadrotor_gym": set(), "avoiding_gym": set(), "gps": set(), "snn_policy": set(),
           "snnpc": {"quadrotor_gym", "avoiding_gym", "gps", "snn_policy"}}
FORBIDDEN_CLIENTS = {"gps": {"torch", "pybullet", "gymnasium", "stable_baselines3"},
                     "snn_policy": {"pybullet"},
                     "quadrotor_gym": {"torch", "stable_baselines3"},
                     "avoiding_gym": {"torch", "stable_baselines3", "pybullet", "scipy",
                                      "matplotlib"}}
# Packages whose every import, besides the standard library, is one of these.
ONLY_CLIENTS = {"avoiding_gym": {"gymnasium", "numpy"}}


def imported_packages(package: str) -> set[str]:
    """Top-level names of every absolute import in the package's source (lazy ones too)."""
    names: set[str] = set()
    for path in (ROOT / package).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names |= {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_a_package_imports_only_the_project_packages_it_may(package):
    others = imported_packages(package) & OURS - {package}
    assert others <= ALLOWED[package], f"{package} imports {sorted(others - ALLOWED[package])}"


@pytest.mark.parametrize("package", sorted(ONLY_CLIENTS))
def test_a_package_imports_only_the_clients_it_may(package):
    others = imported_packages(package) - set(sys.stdlib_module_names) - {package}
    assert others <= ONLY_CLIENTS[package], (
        f"{package} imports {sorted(others - ONLY_CLIENTS[package])}")


@pytest.mark.parametrize("package", sorted(FORBIDDEN_CLIENTS))
def test_importing_a_package_loads_none_of_the_clients_it_must_not(package):
    # A fresh interpreter: what `import package` really loads, lazy imports excluded.
    code = f"import sys, {package}; print(' '.join(sorted(sys.modules)))"
    loaded = subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True,
                            capture_output=True, text=True).stdout.split()
    top = {name.split(".")[0] for name in loaded}
    assert not top & (OURS - {package}), f"import {package} loads {sorted(top & OURS)}"
    assert not top & FORBIDDEN_CLIENTS[package], (
        f"import {package} loads {sorted(top & FORBIDDEN_CLIENTS[package])}")
