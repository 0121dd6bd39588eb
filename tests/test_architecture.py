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


def project_modules() -> dict[str, pathlib.Path]:
    """Every module of the project's packages, by dotted name (a package by its own name)."""
    modules = {}
    for package in sorted(OURS):
        for path in (ROOT / package).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join(parts)] = path
    return modules


def import_graph() -> dict[str, set[str]]:
    """Which project modules each module imports, lazy imports included.

    ``from a.b import c`` counts as an import of the module ``a.b.c`` where that is a module,
    else of ``a.b`` (also when ``a.b`` is the importer's own package: its ``__init__`` then
    runs first); relative imports are resolved; the packages above a target count too, but
    for the importer's own (Python has loaded them before the importer).
    """
    modules = project_modules()

    def owner(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            own: set[str] = set()  # what the importer takes from its own packages by name
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[:len(package.split(".")) - node.level + 1]
                    base = ".".join([*up, base] if base else up)
                targets = [f"{base}.{alias.name}" for alias in node.names]
                if any(target not in modules for target in targets) and base in modules:
                    own.add(base)  # a name defined in the package, not a submodule
            else:
                continue
            for target in targets:
                module = owner(target)
                while module:  # the target and the packages above it
                    if module != name and (not name.startswith(f"{module}.") or module in own):
                        graph[name].add(module)
                    module = module.rpartition(".")[0] if "." in module else None
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for other in sorted(graph[node]):
            if other not in index:
                visit(other)
                low[node] = min(low[node], low[other])
            elif other in stack:
                low[node] = min(low[node], index[other])
        if low[node] == index[node]:
            component = []
            while not component or component[-1] != node:
                component.append(stack.pop())
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def test_no_module_imports_itself_through_others():
    assert cycles(import_graph()) == []


def test_the_cycle_finder_finds_a_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(graph) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []
