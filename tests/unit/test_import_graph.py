"""The house's import rules: no import cycle, and each room imports only the rooms below it.

No module of uavlink/, vehicles/ or ground/ is part of an import cycle.

Edges are the imports a module makes when it is imported or type-checked: those at module
level, including ``if TYPE_CHECKING:`` blocks (a cycle there is one for mypy and for a
reader all the same). Imports inside functions are the project's deliberate lazy imports
(``uavlink.cli`` imports only the chosen subcommand's module; heavy modules such as numba or
zenoh are imported when a command needs them) and run after every module is loaded, so they
cannot deadlock an import; they are checked separately: none may close a cycle with the
module-level graph either, unless listed in ``LAZY_CYCLES_ALLOWED`` with its reason.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("uavlink", "vehicles", "ground")

# (importer, imported) pairs of function-level imports allowed to close a cycle, with why.
LAZY_CYCLES_ALLOWED: dict[tuple[str, str], str] = {}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for d in PACKAGES for p in sorted((ROOT / d).rglob("*.py"))}


def _targets(
    node: ast.Import | ast.ImportFrom, module: str, known: set[str], is_pkg: bool
) -> set[str]:
    """The project modules an import statement loads (``from a import b`` loads ``a.b`` if
    that is a module, else ``a``)."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        if node.level:
            base = module.split(".")
            base = base[: len(base) - node.level + (1 if is_pkg else 0)]
            prefix = ".".join(base + ([node.module] if node.module else []))
        else:
            prefix = node.module or ""
        names = [prefix] + [f"{prefix}.{a.name}" for a in node.names]
    found = set()
    for name in names:
        while name and name not in known:  # `import a.b.c` loads a.b.c (and its parents)
            name = name.rpartition(".")[0]
        if name:
            found.add(name)
    return found


def _imports(modules: dict[str, Path]) -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    """Per module: the project modules imported at module level, and inside functions."""
    known = set(modules)
    eager: dict[str, set[str]] = {m: set() for m in modules}
    lazy: dict[str, set[str]] = {m: set() for m in modules}

    def walk(node: ast.AST, module: str, is_pkg: bool, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                targets = _targets(child, module, known, is_pkg) - {module}
                (lazy if in_function else eager)[module] |= targets
            walk(
                child,
                module,
                is_pkg,
                in_function
                or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)),
            )

    for module, path in modules.items():
        walk(ast.parse(path.read_text(), str(path)), module, path.name == "__init__.py", False)
    # Not an edge: a submodule's import first importing its package, which Python finishes
    # before the submodule runs (the packages' __init__ import no submodule).
    return eager, lazy


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_module_level_import_cycle() -> None:
    eager, _ = _imports(_modules())
    assert sum(len(t) for t in eager.values()) > 50  # the walk sees the project's imports
    assert "uavlink.mavlink.commands" in eager["uavlink.mavlink.endpoint"]
    assert _cycles(eager) == []


def test_no_function_level_import_closes_a_cycle() -> None:
    eager, lazy = _imports(_modules())
    closing = []
    for module, targets in lazy.items():
        for target in targets:
            graph = {m: set(t) for m, t in eager.items()}
            graph[module].add(target)
            if any(module in c and target in c for c in _cycles(graph)):
                closing.append((module, target))
    assert (
        sum(len(t) for t in lazy.values()) > 0
    )  # e.g. uavlink.engines.batch imports the compiled tick lazily
    assert sorted(set(closing) - set(LAZY_CYCLES_ALLOWED)) == []


def test_the_cycle_check_sees_a_cycle() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


# room -> the project rooms its modules may import (docs/architecture.md, "The rooms").
# A room is a subpackage of uavlink (or a top-level module: errors, cli), or one of the two
# program packages at the top, vehicles/ and ground/, built on the library.
ROOMS: dict[str, set[str]] = {
    "core": set(),
    "scenario": {"core", "errors"},
    "bus": {"process", "errors"},
    "mavlink": {"core"},
    "log": {"core", "bus", "errors", "extras"},
    "process": {"errors"},
    "control": {"core", "scenario", "bus"},
    "operator": {"core", "scenario", "bus", "errors"},
    "engines": {
        "core",
        "scenario",
        "bus",
        "log",
        "process",
        "control",
        "operator",
        "mavlink",
        "errors",
    },
    "analysis": {"core", "scenario", "bus", "log", "control", "errors", "extras"},
    "commands": {
        "core",
        "scenario",
        "bus",
        "log",
        "control",
        "engines",
        "analysis",
        "process",
        "cli",
        "errors",
        "extras",
    },
    "testing": {
        "bus",
        "log",
        "mavlink",
        "process",
        "engines",
        "analysis",
        "operator",
        "scenario",
        "errors",
    },
    "cli": {"errors"},
    "errors": set(),
    "extras": {"errors"},  # the optional installs and the one error for a missing one
    # the programs on top: they may import any library room, never each other
    "vehicles": {"core", "scenario", "bus", "mavlink", "control", "process", "cli", "errors"},
    "ground": {
        "core",
        "scenario",
        "bus",
        "log",
        "mavlink",
        "control",
        "operator",
        "process",
        "cli",
        "errors",
    },
}
# what the core may not import: it is maths over numbers, with no I/O, threads or clocks
CORE_FORBIDDEN = {
    "socket", "select", "selectors", "threading", "multiprocessing", "subprocess", "asyncio",
    "time", "signal", "zenoh", "mcap", "pymavlink", "msgspec", "numba",
}  # fmt: skip


def _room(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] in ("vehicles", "ground"):
        return parts[0]
    if parts[0] != "uavlink" or len(parts) == 1:
        return None  # uavlink/__init__ and __main__ are the package's doors
    return parts[1] if parts[1] != "__main__" else None


def _external_imports(path: Path) -> set[str]:
    """Top-level names of every module ``path`` imports, at any level of the file."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_every_room_imports_only_the_rooms_it_may() -> None:
    eager, lazy = _imports(_modules())
    broken = []
    rooms_seen = set()
    for module in eager:
        room = _room(module)
        if room is None:
            continue
        assert room in ROOMS, f"{module}: room {room!r} has no rule in ROOMS"
        rooms_seen.add(room)
        for target in eager[module] | lazy[module]:
            other = _room(target)
            if other is not None and other != room and other not in ROOMS[room]:
                broken.append(f"{module} imports {target}")
    assert {
        "core",
        "bus",
        "mavlink",
        "log",
        "control",
        "engines",
        "vehicles",
        "ground",
    } <= rooms_seen
    assert broken == []


def test_the_library_never_imports_the_programs() -> None:
    """uavlink/ is the library; vehicles/ and ground/ are programs built on it. The console
    script names their modules as strings (uavlink.cli.COMMANDS) and imports the chosen one."""
    eager, lazy = _imports(_modules())
    into_programs = sorted(
        f"{module} imports {target}"
        for module in eager
        if module.split(".")[0] == "uavlink"
        for target in eager[module] | lazy[module]
        if target.split(".")[0] in ("vehicles", "ground")
    )
    assert into_programs == []
    import uavlink.cli

    programs = {m.split(".")[0] for m, _ in uavlink.cli.COMMANDS.values()}
    assert programs == {"uavlink", "vehicles", "ground"}


def test_the_core_does_no_io_and_keeps_no_time() -> None:
    modules = {m: p for m, p in _modules().items() if _room(m) == "core"}
    assert len(modules) >= 5
    found = {m: sorted(_external_imports(p) & CORE_FORBIDDEN) for m, p in modules.items()}
    assert {m: f for m, f in found.items() if f} == {}


def test_the_room_check_sees_a_forbidden_import(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text("import os\n\ndef f():\n    import zenoh.ext\n    from time import sleep\n")
    assert _external_imports(bad) & CORE_FORBIDDEN == {"zenoh", "time"}


def test_the_architecture_doc_names_the_rooms_and_rules_of_rooms() -> None:
    """docs/architecture.md's table of rooms: one row per room of ROOMS, each row's "may
    import" column the rule this test holds."""
    import re

    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    rows = re.findall(r"^\| `(\w+)` \| [^|]+ \| ([^|]+) \|", text, re.M)
    documented = {
        room: set() if rule.strip() == "—" else {r.strip() for r in rule.split(",")}
        for room, rule in rows
    }
    assert documented == ROOMS
