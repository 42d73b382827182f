"""The package's modules import one another without cycles (no module imports its importer)."""

import ast
import pathlib

import apeg_mjx

ROOT = pathlib.Path(apeg_mjx.__file__).parent


def _modules() -> dict[str, pathlib.Path]:
    out = {}
    for f in ROOT.rglob("*.py"):
        parts = ("apeg_mjx",) + f.relative_to(ROOT).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


def _imports(name: str, path: pathlib.Path, modules) -> set[str]:
    """The package modules ``name`` imports anywhere in its file (functions included)."""
    found = set()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            for a in node.names:
                sub = f"{base}.{a.name}"
                found.add(sub if sub in modules else base)
    return {m for m in found if m in modules and m != name and m != "apeg_mjx"}


def test_no_import_cycles():
    modules = _modules()
    graph = {m: _imports(m, f, modules) for m, f in modules.items()}
    assert graph["apeg_mjx.eval"] >= {"apeg_mjx.protocol"}  # the walk sees imports
    state, cycles = {}, []

    def visit(m, stack):
        state[m] = "open"
        for n in sorted(graph[m]):
            if state.get(n) == "open":
                cycles.append(stack[stack.index(n):] + [n])
            elif n not in state:
                visit(n, stack + [n])
        state[m] = "done"

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_package_modules_stay_readable():
    """No module of the package is over 500 lines (split it along its concerns)."""
    long = {m: n for m, f in _modules().items() if (n := len(f.read_text().splitlines())) > 500}
    assert not long, long
