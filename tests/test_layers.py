"""The import rules of docs/architecture.md, checked on the source: every import (module level or
inside a function) goes to the module's own layer or a lower one, and no modules import each
other in a circle. Reads the files as text (ast); imports nothing of the project."""
from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("core", "fz_blender_addon", "operators")


def layers() -> list[tuple[str, list[str]]]:
    """(layer, module prefixes), lowest first, from the ```layers block of docs/architecture.md."""
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    block = re.search(r"```layers\n(.*?)```", text, re.S)
    assert block, "docs/architecture.md has no ```layers block"
    out = []
    for line in block.group(1).strip().splitlines():
        name, _, mods = line.partition(":")
        out.append((name.strip(), mods.split()))
    return out


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(path: Path) -> set[str]:
    """The project modules ``path`` imports, as absolute dotted names (relative imports resolved;
    ``from pkg import name`` counts as ``pkg.name`` when that is a module, else ``pkg``)."""
    mod = module_name(path)
    package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out.add(target)
            out.update(f"{target}.{a.name}" for a in node.names)
    known = set(all_modules())
    return {m for m in out if m in known and m != mod}


def all_modules() -> dict[str, Path]:
    found = {}
    for pkg in PACKAGES:
        for p in (ROOT / pkg).rglob("*.py"):
            found[module_name(p)] = p
    return found


def layer_of(mod: str, table) -> int | None:
    best, best_len = None, -1
    for i, (_, prefixes) in enumerate(table):
        for pre in prefixes:
            if (mod == pre or mod.startswith(pre + ".")) and len(pre) > best_len:
                best, best_len = i, len(pre)
    return best


def graph() -> dict[str, set[str]]:
    return {m: imports_of(p) for m, p in all_modules().items()}


def test_every_module_has_a_layer():
    table = layers()
    assert imports_of(ROOT / "core" / "__init__.py") == set()  # the package itself: a name, no layer
    missing = sorted(m for m in all_modules() if m != "core" and layer_of(m, table) is None)
    assert not missing, f"modules in no layer of docs/architecture.md: {missing}"


def test_no_import_goes_up_a_layer():
    table = layers()
    up = []
    for mod, deps in graph().items():
        mine = layer_of(mod, table)
        for dep in deps:
            theirs = layer_of(dep, table)
            if theirs is not None and mine is not None and theirs > mine:
                up.append(f"{mod} ({table[mine][0]}) imports {dep} ({table[theirs][0]})")
    assert not up, "imports up the layers:\n" + "\n".join(sorted(up))


def test_no_import_circles():
    g = graph()
    # a package's __init__ re-exporting its modules is not a circle with them
    for mod in g:
        g[mod] = {d for d in g[mod] if not (d != mod and mod.startswith(d + ".") and all_modules()[d].name == "__init__.py")}
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in g[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    assert not cycles, f"modules that import each other in a circle: {cycles}"


def test_the_checker_resolves_relative_imports(tmp_path):
    """Known answer: core/fit/fitting.py imports these (relative imports, one and two dots)."""
    deps = imports_of(ROOT / "core" / "fit" / "fitting.py")
    assert {"core.fit.energy", "core.freezone.from_config", "core.fit.zone_schedule", "core.errors"} <= deps
