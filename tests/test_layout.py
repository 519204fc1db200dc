"""The package's shape: imports point down the layers, no import cycles, small modules.

The import graph is read from the source (ast), every import counted: module level, inside
functions, and under TYPE_CHECKING. The layer order is the README's ("Where things live").
"""

from __future__ import annotations

import ast
import re
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "gnochi_core"

#: Lowest first: a unit may import only the units before it (and itself).
LAYERS = (
    "util",
    "body",
    "pose",
    "rig",
    "io",
    "collision",
    "synth",
    "models",
    "dataset",
    "copilot",
    "render",
    "bench",
    "cli",
    "__main__",
)
#: The add-on sits above everything in gnochi_core.
ADDON = "blender_addon"
MAX_LINES = 600
MAX_PREFIX_FAMILY = 3


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _sources() -> dict[str, Path]:
    files = sorted((ROOT / PACKAGE).rglob("*.py")) + sorted((ROOT / ADDON).glob("*.py"))
    return {_module_name(p): p for p in files}


def _imports(name: str, path: Path, modules: set[str]) -> set[str]:
    """The project modules `name` imports (a `from pkg import sub` counts as pkg.sub)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            # `from pkg import sub` names the submodule; only other names make pkg a target
            subs = [f"{mod}.{a.name}" for a in node.names]
            targets = subs + ([mod] if any(t not in modules for t in subs) else [])
        else:
            continue
        for t in targets:
            # the deepest project module that t names (gnochi_core.a.b.Name -> gnochi_core.a.b)
            while t and t not in modules:
                t = t.rpartition(".")[0]
            if t and t != name and t != PACKAGE:
                out.add(t)
    return out


def _graph() -> dict[str, set[str]]:
    src = _sources()
    mods = set(src)
    return {m: _imports(m, p, mods) for m, p in src.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected component with more than one node (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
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
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _unit(module: str) -> str:
    """gnochi_core.collision.sdf.fast -> 'collision'; blender_addon.bridge -> 'blender_addon'."""
    parts = module.split(".")
    if parts[0] == ADDON:
        return ADDON
    return parts[1] if len(parts) > 1 else PACKAGE


def test_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_module_cycle():
    assert _cycles(_graph()) == []


@pytest.mark.parametrize("depth", [1, 2])
def test_no_package_cycle(depth):
    """Collapse modules to their package at this depth below gnochi_core (1: collision, body,
    ...; 2: collision.sdf, collision.resolver, ...) and look for cycles between packages."""
    src = _sources()
    packages = {m for m, p in src.items() if p.name == "__init__.py"}

    def pkg(m):
        parts = m.split(".")
        for k in range(min(len(parts), depth + 1), 0, -1):
            cand = ".".join(parts[:k])
            if cand in packages:
                return cand
        return m

    collapsed = defaultdict(set)
    for m, targets in _graph().items():
        for t in targets:
            a, b = pkg(m), pkg(t)
            if a != b and not b.startswith(a + ".") and not a.startswith(b + "."):
                collapsed[a].add(b)
    assert _cycles(dict(collapsed)) == []


def test_layer_order_is_the_readme_order():
    readme = (ROOT / "README.md").read_text()
    line = next(ln for ln in readme.splitlines() if ln.startswith("Layers, lowest first:"))
    assert re.findall(r"`([\w_]+)`", line) == [u for u in LAYERS if u != "__main__"] + [ADDON]


def test_imports_point_down_the_layers():
    order = {u: i for i, u in enumerate(LAYERS)}
    order[ADDON] = len(LAYERS)
    order[PACKAGE] = -1  # gnochi_core/__init__.py: the version only
    bad = []
    for m, targets in _graph().items():
        um = _unit(m)
        assert um in order, (
            f"{m}: unit {um!r} is not in the layer list; add it to LAYERS and README"
        )
        for t in targets:
            ut = _unit(t)
            if ut != um and order[ut] > order[um]:
                bad.append(f"{m} -> {t}")
    assert bad == []


def test_modules_stay_small():
    long = {
        m: n for m, p in _sources().items() if (n := len(p.read_text().splitlines())) > MAX_LINES
    }
    assert long == {}


def test_no_flat_file_families():
    """A folder with 4+ modules sharing a name prefix (resolver_*, sdf_*) wants a subpackage."""
    bad = {}
    for folder in [
        ROOT / PACKAGE,
        *[d for d in (ROOT / PACKAGE).rglob("*") if d.is_dir()],
        ROOT / ADDON,
    ]:
        names = [p.stem for p in folder.glob("*.py") if p.stem != "__init__"]
        families = defaultdict(list)
        for n in names:
            if "_" in n:
                families[n.split("_")[0]].append(n)
        for prefix, members in families.items():
            if prefix in names:
                members.append(prefix)
            if len(members) > MAX_PREFIX_FAMILY:
                bad[f"{folder.relative_to(ROOT)}/{prefix}_*"] = sorted(members)
    assert bad == {}


def test_readme_table_matches_the_tree():
    readme = (ROOT / "README.md").read_text()
    start = readme.index("## Where things live")
    table = readme[start : readme.index("\n## ", start + 5)]
    listed = set(re.findall(r"\| `gnochi_core/([\w_]+)(?:/|\.py)`", table))
    tree = {
        p.name
        for p in (ROOT / PACKAGE).iterdir()
        if p.is_dir() and not p.name.startswith(("_", "."))
    }
    tree |= {p.stem for p in (ROOT / PACKAGE).glob("*.py") if not p.stem.startswith("__")}
    assert listed == tree


def test_test_files_have_unique_names():
    """pytest imports test files by basename (the folders have no __init__.py): two files of
    one name in tests/ and tests/blender/ stop the whole run at collection."""
    tests = Path(__file__).resolve().parent
    names = [p.name for p in tests.rglob("test_*.py")]
    dup = sorted({n for n in names if names.count(n) > 1})
    assert not dup, f"test files sharing a name: {dup}; rename one"
