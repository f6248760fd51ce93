"""The layering of vgt_sym: no import cycles; the library parses no arguments and prints nothing.

The import graph is read from the source with ast (every import, at module level or inside a
function: a lazy import that closes a cycle is a layering fault too, only a later one), so the
test does not depend on the order in which modules happen to be imported.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import vgt_sym

PKG = Path(vgt_sym.__file__).resolve().parent
CLI = PKG / "cli"
ROOT = Path(__file__).resolve().parent.parent


def _modules() -> dict[str, Path]:
    """Dotted name -> file of every module of vgt_sym (a package is its __init__.py)."""
    out = {}
    for path in sorted(PKG.rglob("*.py")):
        parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _package_of(name: str, path: Path) -> str:
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The modules of vgt_sym that module ``name`` imports."""
    found = set()
    pkg = _package_of(name, path)
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join(base + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            # "from P import x" imports the submodule P.x when there is one, else P itself
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base
                       for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in modules:  # "import vgt_sym.cli.main" -> that module
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a list of nodes, or None (depth-first search)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph[n]):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state and (c := visit(m)):
                return c
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (c := visit(n)):
            return c
    return None


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {n: _imports(n, p, modules) for n, p in modules.items()}


def test_import_graph_is_acyclic():
    graph = _graph()
    assert "vgt_sym.cli.main" in graph and "vgt_sym.report" in graph
    cycle = _cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_cycle_finder_finds_the_cycle_there_was():
    """The check would have caught the old cli -> studies -> report -> cli cycle."""
    graph = _graph()
    graph["vgt_sym.report"] = graph["vgt_sym.report"] | {"vgt_sym.cli.main"}
    cycle = _cycle(graph)
    assert cycle is not None and "vgt_sym.report" in cycle and "vgt_sym.cli.main" in cycle


def test_library_does_not_depend_on_the_cli():
    graph = _graph()
    for name, deps in graph.items():
        if not name.startswith("vgt_sym.cli"):
            assert not {d for d in deps if d.startswith("vgt_sym.cli")}, name


def test_library_modules_parse_no_arguments_and_print_nothing():
    """Only vgt_sym.cli talks to the user: no argparse, print() or sys.stdout/stderr elsewhere."""
    offenders = []
    for name, path in _modules().items():
        if path.is_relative_to(CLI):
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import | ast.ImportFrom):
                mods = [a.name for a in node.names] if isinstance(node, ast.Import) \
                    else [node.module or ""]
                if any(m.split(".")[0] == "argparse" for m in mods):
                    offenders.append(f"{name}:{node.lineno} imports argparse")
            elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) \
                    and node.func.id == "print":
                offenders.append(f"{name}:{node.lineno} calls print")
            elif isinstance(node, ast.Attribute) and node.attr in ("stdout", "stderr") \
                    and isinstance(node.value, ast.Name) and node.value.id == "sys":
                offenders.append(f"{name}:{node.lineno} uses sys.{node.attr}")
    assert not offenders, offenders


def test_every_module_imports_in_a_fresh_interpreter():
    """Every module (the CLI's too) imports, leaves first, in an interpreter of its own."""
    names = sorted((n for n in _modules() if n != "vgt_sym.cli.__main__"),
                   key=lambda n: (-n.count("."), n))
    code = "import importlib, sys\nfor n in sys.argv[1:]:\n    importlib.import_module(n)\n"
    r = subprocess.run([sys.executable, "-c", code, *names], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr


def test_the_repository_refers_to_no_file_outside_it():
    """The conventions are the project's own (docs/conventions.md): no tracked file points at
    a conventions or paper file that a user who clones the repository does not have."""
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout.split()
    outside = ("MODEL" + ".md", "shared" + "/paper", "../" + "shared")  # not matching itself
    hits = []
    for name in files:
        path = ROOT / name
        if path.suffix in {".png", ".casadi"} or not path.is_file():
            continue
        text = path.read_text(errors="replace")
        hits += [f"{name}: {word}" for word in outside if word in text]
    assert not hits, hits
    assert (ROOT / "docs" / "conventions.md").is_file()
    assert "docs/conventions.md" in (ROOT / "README.md").read_text()
