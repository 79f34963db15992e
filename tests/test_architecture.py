"""The house's layout, checked from the source (issue 18): imports point one way between the packages, no two
modules import each other (directly or round a loop), and modules stay small (DESIGN.md section 2: under about
600 lines; the leader process's modules under 400).

Oracle: the import statements themselves (``ast``), every one of them, at module level or inside a function
(a lazy import hides a loop from Python, not from a reader); imports under ``if TYPE_CHECKING:`` are for type
names only and do not count.
"""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: From the ground up: a package may import those before it, never those after it.
LAYERS = ("mavwire", "swarm_scenario", "link", "swarm_sim", "groundstation", "swarm")


def modules() -> dict[str, tuple[Path, bool]]:
    """Every module of the packages: dotted name -> (file, is a package's ``__init__``)."""
    out = {}
    for pkg in LAYERS:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            is_pkg = parts[-1] == "__init__"
            out[".".join(parts[:-1] if is_pkg else parts)] = (f, is_pkg)
    return out


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            skip |= {id(n) for n in ast.walk(node)}
    return skip


def imports_of(name: str, path: Path, is_pkg: bool) -> set[str]:
    """The dotted names a module imports (a ``from X import y`` counts as X and X.y), relative ones resolved."""
    tree = ast.parse(path.read_text())
    skip = _type_checking_nodes(tree)
    out = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_pkg else name.split(".")[:-1]
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            out |= {target} | {f"{target}.{a.name}" for a in node.names}
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
    return out


def graph() -> dict[str, set[str]]:
    mods = modules()
    g = {}
    for name, (path, is_pkg) in mods.items():
        # (a submodule importing its own package's __init__ is how re-exports work, not a loop)
        g[name] = {t for t in imports_of(name, path, is_pkg) if t in mods and t != name
                   and not name.startswith(t + ".")}
    return g


def test_the_packages_import_downwards_only():
    """mavwire, swarm_scenario, link, swarm_sim, groundstation, swarm (the research API): each imports only packages
    before it."""
    bad = []
    for name, targets in graph().items():
        here = LAYERS.index(name.split(".")[0])
        bad += [f"{name} imports {t}" for t in sorted(targets) if LAYERS.index(t.split(".")[0]) > here]
    assert not bad, "\n".join(bad)


def test_no_import_loops():
    """No set of modules imports itself round a loop (Tarjan's strongly connected components)."""
    g = graph()
    index, low, stack, on, loops = {}, {}, [], set(), []

    def visit(v):  # (recursive: the import graph is a few dozen levels deep)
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
                loops.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    assert not loops, loops


#: Inside groundstation, the rooms: a room may import those before it, never those after it (the command line
#: and the launcher, which start everything, import anything).
ROOMS = ("groundstation.policies", "groundstation.record", "groundstation.lab")
#: What flies: the leader process and what it runs with; none of it imports the lab.
FLIGHT = ("groundstation.leader", "groundstation.collector", "groundstation.connections",
          "groundstation.flight_watch", "groundstation.secrets")


def _room(name: str) -> int | None:
    return next((i for i, r in enumerate(ROOMS) if name == r or name.startswith(r + ".")), None)


def test_the_rooms_of_groundstation_import_in_order_and_the_leader_never_imports_the_lab():
    """policies, then record, then lab; the leader and the modules it flies with import policies and record, not
    the lab (issue 18: the lab is its own package, and the leader keeps only what it needs to fly)."""
    bad = []
    for name, targets in graph().items():
        here = _room(name)
        flies = any(name == f or name.startswith(f + ".") for f in FLIGHT)
        for t in sorted(targets):
            there = _room(t)
            if there is None:
                continue
            if here is not None and there > here:
                bad.append(f"{name} imports {t} (a later room)")
            elif flies and ROOMS[there] == "groundstation.lab":
                bad.append(f"{name} imports {t} (the leader needs no lab)")
    assert not bad, "\n".join(bad)


def test_the_view_reads_the_record_and_imports_neither_the_lab_nor_the_processes_it_watches():
    """groundstation.view (swarm view) is an onlooker: it decodes the fabric and reads results folders (link,
    record, policies' Budget); it imports no lab, leader, launcher or collector, so watching a run cannot change
    it."""
    bad = [f"{name} imports {t}" for name, targets in graph().items()
           if name == "groundstation.view" or name.startswith("groundstation.view.")
           for t in sorted(targets)
           if any(t == x or t.startswith(x + ".") for x in ("groundstation.lab", "groundstation.leader",
                                                            "groundstation.launcher", "groundstation.collector"))]
    assert any(n.startswith("groundstation.view.") for n in graph()), "the scanner does not see groundstation.view"
    assert not bad, "\n".join(bad)


def test_the_scanner_sees_a_loop_and_an_upward_import(tmp_path, monkeypatch):
    """The checks above can fail: two modules that import each other (one lazily), and mavwire importing
    groundstation, are both found."""
    for pkg in LAYERS:
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text("")
    (tmp_path / "link" / "a.py").write_text("from .b import x\n")
    (tmp_path / "link" / "b.py").write_text("def x():\n    from .a import y\n")
    (tmp_path / "mavwire" / "c.py").write_text("from groundstation import policies\n")
    (tmp_path / "groundstation" / "policies.py").write_text("")
    monkeypatch.setitem(globals(), "ROOT", tmp_path)
    g = graph()
    assert g["link.a"] == {"link.b"} and g["link.b"] == {"link.a"}
    assert "groundstation.policies" in g["mavwire.c"]


def test_modules_stay_small():
    """No module over 600 lines; the leader process's (groundstation/leader/) over 400."""
    big = []
    for name, (path, _) in modules().items():
        n = len(path.read_text().splitlines())
        limit = 400 if name.startswith("groundstation.leader") else 600
        if n > limit:
            big.append(f"{path.relative_to(ROOT)}: {n} lines (limit {limit})")
    assert not big, "\n".join(big)
