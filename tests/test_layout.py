"""The layout of docs/design.md, checked: each package imports only packages on floors below
it (or its own), and nothing outside the CLI imports the CLI. Lazy imports inside functions
count; imports under ``if TYPE_CHECKING:`` do not (they are types, not dependencies)."""

from __future__ import annotations

import ast
import importlib
import itertools
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "shire_dsl"

# Floors, bottom to top (docs/design.md, "One job per part"). Modules at the package root
# are placed where they belong.
FLOORS = {
    "lang": 1, "watchdog": 1, "_lazy": 1,
    "io": 2, "registry": 2,
    "compiler": 3,
    "guide": 4,
    "ppo": 5, "sb3": 5, "bench": 5, "hyperparams": 5,
    "explain": 6, "export": 6, "fit": 6, "lsp": 6,
    "cli": 7, "__main__": 8,
}


def _part(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if parts[0] == "shire_dsl" and len(parts) > 1 else None


def _import_nodes(path: Path) -> list[ast.Import | ast.ImportFrom]:
    """Every import statement of a module, inside functions too, but not under
    ``if TYPE_CHECKING:``."""
    tree = ast.parse(path.read_text())
    skip: set[int] = set()
    for node in ast.walk(tree):  # imports under `if TYPE_CHECKING:`
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip |= {id(n) for b in node.body for n in ast.walk(b)}
    return [n for n in ast.walk(tree)
            if isinstance(n, ast.Import | ast.ImportFrom) and id(n) not in skip]


def _imports(path: Path) -> list[tuple[int, str]]:
    out = []
    for node in _import_nodes(path):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] if _part(node.module) else [
                f"{node.module}.{a.name}" for a in node.names if node.module == "shire_dsl"]
            out += [(node.lineno, n) for n in names]
        elif isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
    return [(line, m) for line, m in out if _part(m)]


FILES = sorted(p for p in PKG.rglob("*.py") if p.parent != PKG or p.stem != "__init__")


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(PKG)))
def test_no_module_imports_upward(path: Path):
    rel = path.relative_to(PKG)
    here = rel.parts[0] if len(rel.parts) > 1 else rel.stem
    if here not in FLOORS:
        pytest.fail(f"{rel}: its package {here!r} has no floor in docs/design.md's layout")
    bad = []
    for line, module in _imports(path):
        there = _part(module)
        if there == here or there == "__version__":  # the root only re-exports and versions
            continue
        if there not in FLOORS:
            bad.append(f"line {line}: {module} (no floor)")
        elif FLOORS[there] > FLOORS[here] or (FLOORS[there] == FLOORS[here] and there == "cli"):
            bad.append(f"line {line}: {module} (floor {FLOORS[there]} above {here}'s {FLOORS[here]})")
    assert not bad, f"{rel} imports upward: " + "; ".join(bad)


def _module(path: Path) -> str:
    parts = path.relative_to(PKG.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module(p): p for p in PKG.rglob("*.py")}


def _module_imports(path: Path) -> dict[str, int]:
    """The shire_dsl modules a module imports, each with its first line: ``from P import x``
    imports the module P.x where there is one, else P itself."""
    out: dict[str, int] = {}
    for node in _import_nodes(path):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in MODULES
                     else node.module for a in node.names]
        else:
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
        for name in names:
            if name in MODULES:
                out.setdefault(name, node.lineno)
    return out


def _cycle(graph: dict[str, dict[str, int]], start: str) -> list[str] | None:
    """The shortest import chain from ``start`` back to itself, or None."""
    paths, seen = [[start]], {start}
    while paths:
        path = paths.pop(0)
        for nxt in graph[path[-1]]:
            if nxt == start:
                return [*path, start]
            if nxt not in seen:
                seen.add(nxt)
                paths.append([*path, nxt])
    return None


def test_no_import_cycles():
    """No module imports itself through others, inside a package or across packages: two
    modules that need each other share a piece that belongs in a third (lazy imports inside
    functions count, so hiding one there does not break a cycle)."""
    graph = {m: _module_imports(p) for m, p in MODULES.items()}
    found: dict[frozenset[str], str] = {}
    for m in sorted(graph):
        cycle = _cycle(graph, m)
        if cycle and frozenset(cycle) not in found:
            steps = [f"{a} (line {graph[a][b]})" for a, b in itertools.pairwise(cycle)]
            found[frozenset(cycle)] = " -> ".join([*steps, cycle[-1]])
    assert not found, "import cycles:\n" + "\n".join(found.values())


LAZY = ("shire_dsl.bench", "shire_dsl.compiler", "shire_dsl.explain", "shire_dsl.guide")

# What prints for a person: the CLI, and explain's renderer (its tables, charts and the text of
# --suggest). Only they import it; what computes (explain's analysis included) words nothing
# through them, so a helper both need lives below both (explain/wording.py).
PRINTING = ("shire_dsl.cli", "shire_dsl.explain.render")


def _prints(module: str) -> bool:
    return any(module == p or module.startswith(p + ".") for p in PRINTING)


def _printing_imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of each printing module that ``path`` imports, directly or by a name a
    lazy package (``LAZY``) re-exports from one."""
    out = [(line, m) for m, line in _module_imports(path).items() if _prints(m)]
    for node in _import_nodes(path):
        if isinstance(node, ast.ImportFrom) and node.module in LAZY and node.level == 0:
            where = importlib.import_module(node.module)._WHERE
            out += [(node.lineno, f"{node.module}{where[a.name]}") for a in node.names
                    if a.name in where and _prints(f"{node.module}{where[a.name]}")]
    return out


def test_nothing_that_computes_imports_what_prints():
    bad = [f"{path.relative_to(PKG)}:{line}: imports {module}"
           for name, path in sorted(MODULES.items())
           if not _prints(name) and name != "shire_dsl.__main__"
           for line, module in _printing_imports(path)]
    assert not bad, ("a computing module imports a printing one (move what both need below "
                     "both):\n" + "\n".join(bad))


def test_the_printing_check_sees_the_arrow_it_forbids(tmp_path):
    """The check above finds a direct import, a module import and a lazy re-export."""
    probe = tmp_path / "probe.py"
    probe.write_text("from shire_dsl.explain.render import _fmt\n"
                     "from shire_dsl.explain import render\n"
                     "def f():\n    from shire_dsl.explain import render_suggestions\n"
                     "from shire_dsl.explain.wording import share_of\n")
    assert _printing_imports(probe) == [(1, "shire_dsl.explain.render"),
                                        (4, "shire_dsl.explain.render")]



@pytest.mark.parametrize("package", LAZY)
def test_a_lazy_package_exports_every_name_it_lists_and_no_other(package: str):
    """Each name in ``__all__`` loads from the module its __init__ names (shire_dsl/_lazy.py);
    an unknown name is the usual AttributeError."""
    mod = importlib.import_module(package)
    assert sorted(mod.__all__) == sorted(mod._WHERE)
    missing = [name for name in mod.__all__ if getattr(mod, name, None) is None]
    assert not missing, f"{package} lists {missing} but its modules do not define them"
    with pytest.raises(AttributeError, match=f"module '{package}' has no attribute 'nothing'"):
        mod.nothing  # noqa: B018


# Names Windows reserves for devices, in any case and with any extension: a file so named
# cannot be checked out there (``aux.py`` could not).
WINDOWS_RESERVED = {"con", "prn", "aux", "nul", *(f"{p}{i}" for p in ("com", "lpt") for i in range(1, 10))}


def test_no_module_or_package_has_a_windows_reserved_name():
    paths = [p for p in PKG.rglob("*") if "__pycache__" not in p.parts]
    bad = [str(p.relative_to(PKG)) for p in paths
           if p.name.split(".")[0].strip().lower() in WINDOWS_RESERVED]
    assert paths and not bad, f"Windows reserves these names (rename them): {bad}"


RUN_FILES = ("config.toml", "metrics.csv", "trust.csv", "result.json", "checkpoint.pt")


@pytest.mark.parametrize("path", sorted(PKG.rglob("*.py")), ids=lambda p: str(p.relative_to(PKG)))
def test_run_directory_names_are_spelled_only_in_runlog(path: Path):
    """The run-directory layout is defined once (io/rundir.py); others use its constants.
    Docstrings and help texts may name the files; string literals that are code may not."""
    if path == PKG / "io" / "rundir.py":
        return
    tree = ast.parse(path.read_text())
    docs = {id(n.body[0].value) for n in ast.walk(tree)
            if isinstance(n, ast.Module | ast.FunctionDef | ast.ClassDef | ast.AsyncFunctionDef)
            and n.body and isinstance(n.body[0], ast.Expr)
            and isinstance(n.body[0].value, ast.Constant)}
    bad = [f"{path.relative_to(PKG)}:{n.lineno}: {n.value!r}" for n in ast.walk(tree)
           if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in docs
           and n.value in RUN_FILES]
    assert not bad, "use shire_dsl.io.rundir's *_FILE constants:\n" + "\n".join(bad)
