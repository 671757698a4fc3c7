"""The layering rule of the house: a module imports only from its own layer or the layers below it,
and no imports go in a circle (see docs/ARCHITECTURE.md)."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# Top to bottom; a module may import from its own layer and every layer after it.
LAYERS: list[tuple[str, ...]] = [
    ("app.cli",),
    ("app.demo",),
    ("app.bridge",),
    ("app.eval",),
    ("app.api",),
    ("app.services",),
    ("workers",),
    ("app.localize", "app.nn", "app.baselines"),
    ("app.sim",),
    ("app.runtime", "app.geo", "app.client"),
    ("app.store",),
    ("app.config", "app.errors", "app.datafiles", "app.events", "app"),
]


def layer_of(module: str) -> int:
    """Index in LAYERS of the longest prefix that names `module` (0 = top)."""
    best, best_len = -1, -1
    for index, names in enumerate(LAYERS):
        for name in names:
            if (module == name or module.startswith(name + ".")) and len(name) > best_len:
                best, best_len = index, len(name)
    if best < 0:
        raise AssertionError(f"{module} belongs to no layer: add it to LAYERS")
    return best


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(path: Path, top_level_only: bool = False) -> list[tuple[int, str]]:
    """(line, imported module) of every import of app/workers modules in the file."""
    tree = ast.parse(path.read_text(), str(path))
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    found: list[tuple[int, str]] = []
    for node in nodes:
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
        elif isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
    return [(line, name) for line, name in found if name.split(".")[0] in ("app", "workers")]


def source_files() -> list[Path]:
    return sorted(p for root in ("app", "workers") for p in (REPO / root).rglob("*.py"))


def test_every_module_belongs_to_a_layer() -> None:
    for path in source_files():
        layer_of(module_name(path))


def test_no_module_imports_from_a_layer_above_it() -> None:
    upward = []
    for path in source_files():
        me = module_name(path)
        for line, target in imports_of(path):
            if layer_of(target) < layer_of(me):
                upward.append(f"{path.relative_to(REPO)}:{line} {me} -> {target}")
    assert not upward, "imports that point up the layers:\n" + "\n".join(upward)


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the directed graph, or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def _module_graph() -> dict[str, set[str]]:
    modules = {module_name(p): p for p in source_files()}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        targets = set()
        for _, target in imports_of(path, top_level_only=True):
            while target not in modules and "." in target:  # `from app.x import y` where y is a name
                target = target.rsplit(".", 1)[0]
            if target in modules and target != name:
                targets.add(target)
        graph[name] = targets
    return graph


def test_no_import_cycles_between_modules() -> None:
    assert _cycle(_module_graph()) is None


def test_no_import_cycles_between_packages() -> None:
    def package(module: str) -> str:
        parts = module.split(".")
        return ".".join(parts[:2]) if parts[0] == "app" else parts[0]

    graph: dict[str, set[str]] = {}
    for path in source_files():
        me = package(module_name(path))
        graph.setdefault(me, set()).update(
            package(t) for _, t in imports_of(path) if package(t) != me and package(t) != "app"
        )
    assert _cycle(graph) is None


def test_the_checker_sees_an_upward_import(tmp_path: Path) -> None:
    """The rule above can fail: a store module importing the engine is caught."""
    bad = tmp_path / "bad.py"
    bad.write_text("from app.localize.engine import Engine\n")
    (line, target), = imports_of(bad)
    assert layer_of(target) < layer_of("app.store.regions")
    assert _cycle({"a": {"b"}, "b": {"a"}}) == ["a", "b", "a"]


def calls_of(path: Path, names: set[str]) -> list[tuple[int, str]]:
    """(line, name) of every call of one of `names` (a plain or attribute call) in the file."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Call):
            func = node.func
            name = func.id if isinstance(func, ast.Name) else func.attr if isinstance(func, ast.Attribute) else ""
            if name in names:
                found.append((node.lineno, name))
    return found


def test_the_parts_are_wired_in_one_place() -> None:
    """Only the composition root (app/services.py) builds the stores, engine, worker and encoders;
    the store package opens its stores, and the encoders hand out adapted pairs."""
    allowed = {
        "app/services.py": {"open_stores", "Engine", "Worker", "Encoders"},
        "app/runtime/encoder.py": {"Encoders"},
    }
    wiring = {"open_stores", "Engine", "Worker", "Encoders"}
    places = [
        f"{p.relative_to(REPO)}:{line} {name}"
        for root in ("app", "workers", "scripts") for p in sorted((REPO / root).rglob("*.py"))
        for line, name in calls_of(p, wiring) if name not in allowed.get(str(p.relative_to(REPO)), set())
    ]
    assert not places, "parts wired outside app/services.py:\n" + "\n".join(places)


def test_the_wiring_check_sees_a_call(tmp_path: Path) -> None:
    wired = tmp_path / "wired.py"
    wired.write_text('"""Engine(...) in a docstring is no call."""\nengine = Engine(settings, store, encoders)\n')
    assert calls_of(wired, {"Engine"}) == [(2, "Engine")]
