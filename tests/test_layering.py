"""The data flows one way through the package (STYLE.md): a module imports only from its own layer or the layers
to its left, lazy and TYPE_CHECKING imports included, and nothing imports the CLI."""

from __future__ import annotations

import ast
from pathlib import Path

import prefmoe

LAYERS = ("envs", "data", "prefs", "models", "training", "relabel", "rl", "experiments", "bench", "cli")
"""Left to right; the top-level modules (errors, atomic, config_base, ...) are the foundation, left of all."""
PACKAGE = Path(prefmoe.__file__).parent


def layer(name: str) -> int:
    """The layer of a module path inside the package (`models.prefmoe` -> 3); -1 for a top-level module."""
    head = name.split(".")[0]
    return LAYERS.index(head) if head in LAYERS else -1


def imported(tree: ast.AST) -> list[tuple[str, int]]:
    """(module inside prefmoe, line) of every `import prefmoe.x` / `from prefmoe.x import ...` in `tree`."""
    out = []
    for node in ast.walk(tree):
        names = ([node.module] if isinstance(node, ast.ImportFrom) and node.module and node.level == 0
                 else [a.name for a in node.names] if isinstance(node, ast.Import) else [])
        out += [(n.removeprefix("prefmoe."), node.lineno) for n in names if n.startswith("prefmoe.")]
    return out


def test_every_package_of_the_package_is_in_a_layer() -> None:
    packages = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").exists()}
    assert packages == set(LAYERS)


def test_no_module_imports_from_a_layer_to_its_right() -> None:
    wrong = []
    for path in sorted(PACKAGE.rglob("*.py")):
        module = ".".join(path.relative_to(PACKAGE).with_suffix("").parts)
        for target, line in imported(ast.parse(path.read_text())):
            if layer(target) > layer(module):
                wrong.append(f"{module}:{line} imports {target}")
    assert wrong == []


def test_the_check_sees_a_lazy_import_to_the_right() -> None:
    tree = ast.parse("def f():\n    from prefmoe.cli.main import main\n")
    assert imported(tree) == [("cli.main", 2)] and layer("cli.main") > layer("models.base")
