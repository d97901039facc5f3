"""Scenario text for the generator: TOML tables with their comments, numbers and expressions.

:class:`Block` is one table; :func:`to_toml` writes blocks as a scenario file with the
comments that say what each part is for, :func:`to_dict` gives what ``tomllib`` reads
back from it.  :func:`rnd` and :func:`linear_expr` write numbers and expressions in
``t`` that parse (``wire.expr``) to exactly the rounded values.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["Block", "rnd", "linear_expr", "to_dict", "to_toml"]


@dataclass
class Block:
    """One TOML table: ``name`` ("run", or "obstacle" with ``array``), its comments and keys."""

    name: str
    items: dict[str, object]
    comment: list[str] = field(default_factory=list)
    array: bool = False



def rnd(x: float, nd: int = 4) -> float:
    return round(float(x), nd) + 0.0  # + 0.0 turns -0.0 into 0.0


def linear_expr(const: float, terms: list[tuple[float, str]]) -> str:
    """``const + c1*f1 + c2*f2`` with signs folded in (the expression language has unary minus)."""
    out = f"{rnd(const)!r}"
    for coef, fn in terms:
        c = rnd(coef, 5)
        if c == 0.0:
            continue
        out += f" {'-' if c < 0 else '+'} {abs(c)!r}*{fn}"
    return out



def to_dict(blocks: list[Block], name: str = "") -> dict:
    """The decoded scenario (what ``tomllib.loads(to_toml(blocks))`` gives)."""
    out: dict = {"name": name} if name else {}
    for b in blocks:
        if b.array:
            out.setdefault(b.name, []).append(dict(b.items))
        else:
            out[b.name] = dict(b.items)
    return out


def _value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def to_toml(blocks: list[Block], name: str = "", header: list[str] | None = None) -> str:
    """The scenario file: every table preceded by the comments that say what it is for."""
    lines = [f"# {h}" for h in header or []]
    if name:
        lines.append(f"name = {_value(name)}")
    for b in blocks:
        lines.append("")
        lines += [f"# {c}" for c in b.comment]
        lines.append(f"[[{b.name}]]" if b.array else f"[{b.name}]")
        lines += [f"{k} = {_value(v)}" for k, v in b.items.items()]
    return "\n".join(lines) + "\n"

