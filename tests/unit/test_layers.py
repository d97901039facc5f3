"""The house's layers, checked on the source: every ``import`` (module level, in functions, under
TYPE_CHECKING) of every project module.  No edge against the layer order
wire <- netem <- runtime <- plant <- agent <- world <- corral (application), and inside the agent
spec <- safety <- law <- setup <- process; no cycle, type-only imports included.  No exceptions."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("wire", "netem", "runtime", "plant", "agent", "world", "corral")

#: layer rank of a module (lower layers never import higher ones); longest prefix first
RANKS = (
    ("wire", 0), ("netem", 1), ("runtime", 2), ("plant", 3),
    ("agent.spec", 4), ("agent.safety", 5), ("agent.law", 6), ("agent.setup", 7), ("agent.process", 8),
    ("agent", 8), ("world", 9), ("corral", 10),
)


def rank(module: str) -> int:
    for prefix, r in sorted(RANKS, key=lambda pr: -len(pr[0])):
        if module == prefix or module.startswith(prefix + "."):
            return r
    raise KeyError(module)


def project_modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = path
    return mods


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    """ids of the nodes inside ``if TYPE_CHECKING:`` blocks."""
    inside: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and isinstance(node.test, (ast.Name, ast.Attribute)) \
                and (getattr(node.test, "id", None) or getattr(node.test, "attr", None)) == "TYPE_CHECKING":
            for stmt in node.body:
                inside.update(id(n) for n in ast.walk(stmt))
    return inside


def imports_of(module: str, path: Path, known: set[str], runtime_only: bool = False) -> set[str]:
    """Project modules imported anywhere in ``path`` (relative imports resolved; ``from pkg import sub``
    counts as importing ``pkg.sub`` when that is a module); ``runtime_only``: not the type-only ones."""
    tree = ast.parse(path.read_text(), str(path))
    is_pkg = path.name == "__init__.py"
    base = module.split(".") if is_pkg else module.split(".")[:-1]
    skip = _type_checking_nodes(tree) if runtime_only else set()
    out: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = base[: len(base) - (node.level - 1)]
                target = ".".join(anchor + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            names = [target] + [f"{target}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            if name in known:
                out.add(name)
    out.discard(module)
    return out


def graph(runtime_only: bool = False) -> dict[str, set[str]]:
    mods = project_modules()
    known = set(mods)
    return {m: imports_of(m, p, known, runtime_only) for m, p in mods.items()}


def find_cycle(g: dict[str, set[str]]) -> list[str] | None:
    colour: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        colour[m] = 1
        stack.append(m)
        for n in sorted(g.get(m, ())):
            if colour.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in colour and (c := visit(n)):
                return c
        stack.pop()
        colour[m] = 2
        return None

    for m in sorted(g):
        if m not in colour and (c := visit(m)):
            return c
    return None


def test_the_walker_sees_function_level_and_relative_imports(tmp_path) -> None:
    """The checker itself: an import inside a function and a relative one are edges."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from . import d\n"
                              "def f():\n    from .b import g\n    import pkg.c\n")
    known = {"pkg", "pkg.a", "pkg.b", "pkg.c", "pkg.d"}
    assert imports_of("pkg.a", pkg / "a.py", known) == {"pkg", "pkg.b", "pkg.c", "pkg.d"}
    assert imports_of("pkg.a", pkg / "a.py", known, runtime_only=True) == {"pkg.b", "pkg.c"}
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle() -> None:
    """Type-only imports count: a cycle through annotations is still a circle in the plan."""
    cycle = find_cycle(graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_layers_point_one_way() -> None:
    bad = []
    for m, deps in graph().items():
        for d in deps:
            if d in ("agent", "corral"):  # a package's namespace itself (empty __init__)
                continue
            if rank(d) > rank(m):
                bad.append(f"{m} -> {d}")
            if m.startswith("world") and d.startswith("agent"):
                bad.append(f"{m} -> {d} (the world never imports the agent)")
    assert not bad, "forbidden edges:\n" + "\n".join(sorted(bad))


@pytest.mark.parametrize("module", ["runtime", "plant", "agent", "world"])
def test_lower_layers_take_nothing_of_the_application(module: str) -> None:
    bad = sorted(f"{m} -> {d}" for m, deps in graph().items() if m == module or m.startswith(module + ".")
                 for d in deps if d == "corral" or d.startswith("corral."))
    assert not bad, "\n".join(bad)


def test_the_rank_table_covers_every_module() -> None:
    """A new top-level package must be placed in the order before it can import anything."""
    for m in project_modules():
        rank(m)
