"""The package layering (docs/architecture.md), checked on the import statements of every module.

Layers, bottom up: afsmc_common (0); plant and firmware_model (1, never importing each other);
canframes (2, neither plant nor firmware); closedloop (3); hil, studies, hdl_ref (4); afsmc_cli
(5). A module imports only its own layer or lower ones (same-layer packages at 4 stay apart), no
module imports one that imports it back (function-level imports included), the ECU node's
imports never reach the plant, and no module takes a private (underscore) name from another.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYER = {
    "afsmc_common": 0,
    "plant": 1,
    "firmware_model": 1,
    "canframes": 2,
    "closedloop": 3,
    "hil": 4,
    "studies": 4,
    "hdl_ref": 4,
    "afsmc_cli": 5,
}
#: Pairs in the same layer that must not import each other (either way).
APART = [{"plant", "firmware_model"}, {"hil", "studies"}, {"hil", "hdl_ref"}, {"studies", "hdl_ref"}]
#: Explicit extra rules: package -> packages it must never import.
FORBIDDEN = {
    "canframes": {"plant", "firmware_model"},
    "closedloop": {"hil", "studies", "afsmc_cli", "hdl_ref"},
}


def module_name(path: Path, root: Path = ROOT) -> str:
    rel = path.relative_to(root).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def all_modules(root: Path = ROOT) -> dict[str, Path]:
    mods = {}
    for pkg in LAYER:
        for path in sorted((root / pkg).rglob("*.py")):
            mods[module_name(path, root)] = path
    return mods


def imports_of(path: Path, name: str, known: set[str]) -> list[tuple[str, list[str], int]]:
    """(imported module, names taken from it, line) for every import statement anywhere in the
    file; relative imports resolved; `from pkg import mod` resolves to pkg.mod when it is a module."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                out.append((alias.name, [], node.lineno))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                mod = ".".join(anchor + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod == "__future__":
                continue
            taken = []
            for alias in node.names:
                sub = f"{mod}.{alias.name}"
                if sub in known:
                    out.append((sub, [], node.lineno))
                else:
                    taken.append(alias.name)
            if taken:
                out.append((mod, taken, node.lineno))
    return out


def graph(root: Path = ROOT) -> dict[str, set[str]]:
    mods = all_modules(root)
    known = set(mods)
    g: dict[str, set[str]] = {m: set() for m in mods}
    for m, path in mods.items():
        for target, _, _ in imports_of(path, m, known):
            # The target module itself, else its nearest known parent package.
            t = target
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != m:
                g[m].add(t)
    return g


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(g[v]):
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

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def layer_violations(g: dict[str, set[str]]) -> list[str]:
    bad = []
    for m, targets in g.items():
        src = m.split(".")[0]
        for t in targets:
            dst = t.split(".")[0]
            if dst == src or dst not in LAYER:
                continue
            if LAYER[dst] > LAYER[src]:
                bad.append(f"{m} (layer {LAYER[src]}) imports {t} (layer {LAYER[dst]})")
            elif {src, dst} in APART:
                bad.append(f"{m} imports {t}: {src} and {dst} stay apart")
            elif dst in FORBIDDEN.get(src, set()):
                bad.append(f"{m} imports {t}: {src} never imports {dst}")
    return sorted(bad)


def reachable(g: dict[str, set[str]], start: str) -> set[str]:
    """Every module the import of `start` executes (its imports, transitively, and the packages
    containing each of them, whose __init__ runs first)."""
    seen, todo = set(), [start]
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        parts = m.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts)) if ".".join(parts[:i]) in g]
        todo += sorted(g.get(m, ()))
    return seen


def private_imports(root: Path = ROOT) -> list[str]:
    mods = all_modules(root)
    known = set(mods)
    bad = []
    for m, path in mods.items():
        for target, taken, line in imports_of(path, m, known):
            if target.split(".")[0] not in LAYER:
                continue
            for n in taken:
                if n.startswith("_") and not n.startswith("__"):
                    bad.append(f"{path.relative_to(root)}:{line} takes {n} from {target}")
    return bad


# ------------------------------------------------------------------------------------------ tests

def test_every_package_has_modules():
    mods = all_modules()
    for pkg in LAYER:
        assert any(m == pkg or m.startswith(pkg + ".") for m in mods), f"{pkg} has no modules"


def test_no_module_imports_a_higher_layer_or_a_sibling_it_must_not():
    assert layer_violations(graph()) == []


def test_no_import_cycles():
    assert cycles(graph()) == []


def test_the_ecu_node_never_reaches_the_plant():
    g = graph()
    reach = reachable(g, "hil.nodes.ecu_node")
    assert "closedloop.registry" in reach  # it does look controllers up in the registry
    assert not {m for m in reach if m.split(".")[0] == "plant" or m in ("closedloop.step", "closedloop.loop")}


def test_no_private_names_cross_modules():
    assert private_imports() == []


# The checkers themselves must be able to fail (a test that cannot fail is a defect).

def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    for pkg in LAYER:
        (tmp_path / pkg).mkdir(exist_ok=True)
        (tmp_path / pkg / "__init__.py").touch()
    return tmp_path


def test_checkers_see_violations(tmp_path):
    root = _tree(tmp_path, {
        "plant/a.py": "from firmware_model import b\n",
        "firmware_model/b.py": "def f():\n    from plant import a\n",
        "canframes/c.py": "import closedloop.d\nfrom plant.a import _hidden\n",
        "closedloop/d.py": "from ..studies import e\n",
        "studies/e.py": "from . import f\n",
        "studies/f.py": "from .e import g\n",
    })
    g = graph(root)
    assert g["plant.a"] == {"firmware_model.b"}
    assert g["studies.e"] == {"studies.f"}
    v = layer_violations(g)
    assert any("plant.a" in s and "stay apart" in s for s in v)
    assert any("canframes.c (layer 2) imports closedloop.d" in s for s in v)
    assert any("closedloop.d (layer 3) imports studies.e" in s for s in v)
    cyc = cycles(g)
    assert ["firmware_model.b", "plant.a"] in cyc and ["studies.e", "studies.f"] in cyc
    assert private_imports(root) == ["canframes/c.py:2 takes _hidden from plant.a"]
    assert "firmware_model.b" in reachable(g, "plant.a")


@pytest.mark.parametrize("pkg", sorted(LAYER))
def test_package_folder_exists(pkg):
    assert (ROOT / pkg / "__init__.py").is_file()
