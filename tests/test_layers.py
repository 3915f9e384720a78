"""Imports run one way: envs -> modules -> algorithms -> (checkpoints, transfer, analysis, spec) -> cli.

Every module of the package is parsed (imports inside functions included, no code is run) and no
import may point at a higher layer; a module may import its own layer and the ones below.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "rllib_moore"

# The layer of each package and top-level module; a module inside a package has the package's layer.
LAYERS = {
    "rllib_moore": 0,  # the package's __init__: the version only
    "rllib_moore.errors": 0,
    "rllib_moore.rules": 0,
    "rllib_moore.provenance": 0,
    "rllib_moore.trial_files": 0,
    "rllib_moore.envs": 1,
    "rllib_moore.modules": 2,
    "rllib_moore.algorithms": 3,
    "rllib_moore.checkpoints": 4,
    "rllib_moore.transfer": 4,
    "rllib_moore.analysis": 4,
    "rllib_moore.spec": 4,
    "rllib_moore.reference": 4,
    "rllib_moore.cli": 5,
}


def module_name(path: Path) -> str:
    """rllib_moore/modules/config.py -> rllib_moore.modules.config (a package's __init__: the package)."""
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer_of(name: str) -> int | None:
    """The layer of the longest entry of LAYERS that is `name` or a package above it."""
    parts = name.split(".")
    for end in range(len(parts), 0, -1):
        if ".".join(parts[:end]) in LAYERS:
            return LAYERS[".".join(parts[:end])]
    return None


def is_module(name: str) -> bool:
    """Whether name is a module or package of rllib_moore (a file or folder under the package)."""
    path = PACKAGE.parent.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def imported_names(source: str, module: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, module imported) of every import of the package in source, at any depth."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the module's package, one level up per extra dot
                package = module.split(".") if is_package else module.split(".")[:-1]
                package = package[: len(package) - (node.level - 1)]
                base = ".".join(package + ([base] if base else []))
            # `from pkg import name` imports the submodule pkg.name where there is one
            found += [(node.lineno, f"{base}.{alias.name}" if is_module(f"{base}.{alias.name}") else base)
                      for alias in node.names]
    return [(line, name) for line, name in found if name == "rllib_moore" or name.startswith("rllib_moore.")]


def upward_imports(path: Path) -> list[str]:
    """'file:line imports X (layer n) from layer m' for each import of a higher layer."""
    module = module_name(path)
    own = layer_of(module)
    assert own is not None, f"{module} has no layer; add it (or its package) to LAYERS in tests/test_layers.py"
    rel = path.relative_to(PACKAGE.parent)
    return [f"{rel}:{line} imports {name} (layer {layer_of(name)}) from layer {own}"
            for line, name in imported_names(path.read_text(), module, path.name == "__init__.py")
            if (layer_of(name) or 0) > own]


def package_files() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


def test_no_module_imports_a_higher_layer():
    assert len(package_files()) > 30  # the whole package was found
    upward = [line for path in package_files() for line in upward_imports(path)]
    assert not upward, "imports that point up a layer (move the code down, or the import up):\n" + "\n".join(upward)


def test_no_two_modules_import_each_other():
    """No import cycle between the package's modules, directly or through others, imports inside
    functions included (a package's __init__ counts as the package)."""
    graph = {module_name(p): {n for _, n in imported_names(p.read_text(), module_name(p), p.name == "__init__.py")}
             for p in package_files()}

    def reachable(start: str) -> set[str]:
        seen, stack = set(), [start]
        while stack:
            for name in graph.get(stack.pop(), ()):
                if name not in seen:
                    seen.add(name)
                    stack.append(name)
        return seen

    cycles = sorted(f"{a} -> {b} -> ... -> {a}" for a in graph for b in graph[a] if b != a and a in reachable(b))
    assert not cycles, "modules that import each other (move the shared name down a layer):\n" + "\n".join(cycles)


@pytest.mark.parametrize("source, module, upward", [
    ("from rllib_moore.algorithms import MTPPO\n", "rllib_moore.modules.x", True),
    ("def f():\n    from rllib_moore.transfer import find_base_checkpoint\n", "rllib_moore.modules.x", True),
    ("def f():\n    import rllib_moore.cli\n", "rllib_moore.analysis.report", True),
    ("from .. import checkpoints\n", "rllib_moore.analysis.report", False),
    ("from ..algorithms import mtppo\n", "rllib_moore.modules.x", True),
    ("from rllib_moore import checkpoints\n", "rllib_moore.envs.x", True),
    ("from rllib_moore.modules.config import NetworkConfig\n", "rllib_moore.algorithms.mtppo", False),
    ("from rllib_moore.envs.multitask import OBS\n", "rllib_moore.modules.x", False),
])
def test_the_check_sees_imports_at_any_depth_and_relative(source, module, upward):
    own = layer_of(module)
    found = [name for _, name in imported_names(source, module, False) if layer_of(name) > own]
    assert bool(found) == upward, found
