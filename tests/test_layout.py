"""The code's layout: no import cycle between modules, modules of a size one can read."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"capture2mesh": ROOT / "capture2mesh", "capture2mesh.stages": ROOT / "stages",
            "capture2mesh.pipelines": ROOT / "pipelines"}


def _modules() -> dict[str, Path]:
    found = {}
    for package, folder in PACKAGES.items():
        for path in folder.rglob("*.py"):
            parts = path.relative_to(folder).with_suffix("").parts
            name = ".".join((package, *parts))
            found[name.removesuffix(".__init__")] = path
    return found


def _imported(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The modules `name` imports when it is imported: its module-level imports, not those inside
    functions or under `if TYPE_CHECKING:`."""
    tree = ast.parse(path.read_text())
    targets = set()
    for node in tree.body:
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            continue
        statements = [node] + (list(ast.walk(node)) if isinstance(node, (ast.If, ast.Try)) else [])
        for statement in statements:
            if isinstance(statement, ast.Import):
                targets |= {alias.name for alias in statement.names}
            elif isinstance(statement, ast.ImportFrom) and statement.module:
                base = statement.module
                if statement.level:  # relative: from the module's own package
                    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
                    for _ in range(statement.level - 1):
                        package = package.rpartition(".")[0]
                    base = f"{package}.{base}"
                targets |= {f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base
                            for alias in statement.names}
    return {target.replace("stages.", "capture2mesh.stages.", 1) if target.startswith("stages.") else target
            for target in targets} & set(modules)


def test_no_module_imports_one_that_imports_it_back():
    modules = _modules()
    graph = {name: _imported(name, path, modules) - {name} for name, path in modules.items()}
    cycles, state = [], {}

    def visit(name: str, trail: list[str]) -> None:
        state[name] = "open"
        for target in sorted(graph[name]):
            if state.get(target) == "open":
                cycles.append(" → ".join(trail[trail.index(target):] + [name, target]) if target in trail
                              else f"{name} → {target}")
            elif target not in state:
                visit(target, trail + [name])
        state[name] = "done"

    for name in sorted(graph):
        if name not in state:
            visit(name, [])
    assert len(graph) > 60 and not cycles, cycles


def test_modules_stay_readable():
    long = {str(path.relative_to(ROOT)): n for path in _modules().values()
            if (n := len(path.read_text().splitlines())) > 450}
    assert not long, f"modules over 450 lines: {long}"
