"""The expression language's syntax: tokens, the whitelist grammar and its AST.

User text is never handed to ``eval``: it is tokenised and parsed by a
whitelist grammar into a tiny AST of frozen dataclasses (:data:`Node`).  This
module is the only place that reads expression text; the evaluators in
:mod:`wire.expr_eval` and the interval arithmetic of :mod:`wire.interval`
work on the AST alone.

Grammar (Python precedence, ``**`` binds tighter than unary minus)::

    expr   := term (('+' | '-') term)*
    term   := unary (('*' | '/') unary)*
    unary  := ('-' | '+') unary | power
    power  := atom ('**' unary)?
    atom   := NUMBER | 't' | 'pi' | FUNC '(' expr (',' expr)* ')' | '(' expr ')'

with FUNC one of ``sin cos exp sqrt abs min max``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Union

__all__ = ["ExprError", "Node", "Num", "Var", "Neg", "Bin", "Call", "FUNCTIONS", "CONSTANTS", "parse_ast"]

#: the whitelist: function name -> arity (-1: two or more arguments)
FUNCTIONS = {"sin": 1, "cos": 1, "exp": 1, "sqrt": 1, "abs": 1, "min": -1, "max": -1}
CONSTANTS = {"pi": math.pi}
#: longest accepted source text (a scenario quantity, not a program)
MAX_LENGTH = 2000
#: deepest accepted nesting of the text (parentheses, calls, signs, powers) and of its AST (a
#: chain ``t+t+...`` is a deep tree): the parser, the compilers and the evaluators recurse once
#: or more per level, and 2000 characters could otherwise reach Python's recursion limit
MAX_DEPTH = 100

_TOKEN = re.compile(
    r"\s*(?:(?P<num>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)|(?P<name>[A-Za-z_]\w*)"
    r"|(?P<op>\*\*|[-+*/(),]))"
)


class ExprError(ValueError):
    """Raised for any expression that is not in the language."""


@dataclass(frozen=True)
class Num:
    value: float


@dataclass(frozen=True)
class Var:
    """The time variable ``t``."""


@dataclass(frozen=True)
class Neg:
    arg: "Node"


@dataclass(frozen=True)
class Bin:
    op: str  # one of + - * / **
    left: "Node"
    right: "Node"


@dataclass(frozen=True)
class Call:
    func: str
    args: tuple["Node", ...]


Node = Union[Num, Var, Neg, Bin, Call]


def _tokenize(text: str) -> list[tuple[str, str, int]]:
    tokens: list[tuple[str, str, int]] = []
    pos = 0
    text = text.rstrip()
    while pos < len(text):
        match = _TOKEN.match(text, pos)
        if match is None or match.end() == pos:
            raise ExprError(f"unexpected character {text[pos:].lstrip()[:1]!r} at column {pos + 1}")
        kind = match.lastgroup or ""
        tokens.append((kind, match.group(kind), match.start(kind) + 1))
        pos = match.end()
    return tokens


class _Parser:
    def __init__(self, text: str) -> None:
        self.tokens = _tokenize(text)
        self.i = 0
        self.level = 0  # nesting of unary(), through which every recursion of the grammar passes

    def peek(self) -> tuple[str, str, int] | None:
        return self.tokens[self.i] if self.i < len(self.tokens) else None

    def take(self, value: str | None = None) -> tuple[str, str, int]:
        tok = self.peek()
        if tok is None:
            raise ExprError("unexpected end of expression" + (f", expected {value!r}" if value else ""))
        if value is not None and tok[1] != value:
            raise ExprError(f"expected {value!r} at column {tok[2]}, found {tok[1]!r}")
        self.i += 1
        return tok

    def expr(self) -> Node:
        node = self.term()
        while (tok := self.peek()) is not None and tok[1] in "+-" and tok[0] == "op":
            self.take()
            node = Bin(tok[1], node, self.term())
        return node

    def term(self) -> Node:
        node = self.unary()
        while (tok := self.peek()) is not None and tok[1] in ("*", "/"):
            self.take()
            node = Bin(tok[1], node, self.unary())
        return node

    def unary(self) -> Node:
        tok = self.peek()
        self.level += 1
        if self.level > MAX_DEPTH:
            raise ExprError(f"nested deeper than {MAX_DEPTH} levels" + (f" at column {tok[2]}" if tok else ""))
        try:
            if tok is not None and tok[1] in ("-", "+"):
                self.take()
                arg = self.unary()
                return Neg(arg) if tok[1] == "-" else arg
            return self.power()
        finally:
            self.level -= 1

    def power(self) -> Node:
        base = self.atom()
        tok = self.peek()
        if tok is not None and tok[1] == "**":
            self.take()
            return Bin("**", base, self.unary())
        return base

    def atom(self) -> Node:
        kind, value, col = self.take()
        if kind == "num":
            return Num(float(value))
        if kind == "name":
            if value == "t":
                return Var()
            if value in CONSTANTS:
                return Num(CONSTANTS[value])
            if value in FUNCTIONS:
                self.take("(")
                args = [self.expr()]
                while (tok := self.peek()) is not None and tok[1] == ",":
                    self.take()
                    args.append(self.expr())
                self.take(")")
                arity = FUNCTIONS[value]
                if arity > 0 and len(args) != arity:
                    raise ExprError(f"{value}() takes {arity} argument, got {len(args)} (column {col})")
                if arity < 0 and len(args) < 2:
                    raise ExprError(f"{value}() takes at least 2 arguments (column {col})")
                return Call(value, tuple(args))
            raise ExprError(f"unknown name {value!r} at column {col} (allowed: t, pi, {', '.join(FUNCTIONS)})")
        if value == "(":
            node = self.expr()
            self.take(")")
            return node
        raise ExprError(f"unexpected {value!r} at column {col}")


def parse_ast(text: str) -> Node:
    """The AST of ``text``, or :class:`ExprError` for anything outside the language.

    The checks run in this order (type, length, empty, grammar, trailing tokens) so
    that a scenario error names the first thing wrong with the text.
    """
    if not isinstance(text, str):
        raise ExprError(f"expected an expression string, got {type(text).__name__}")
    if len(text) > MAX_LENGTH:
        raise ExprError(f"expression longer than {MAX_LENGTH} characters")
    parser = _Parser(text)
    if parser.peek() is None:
        raise ExprError("empty expression")
    ast = parser.expr()
    if parser.peek() is not None:
        tok = parser.peek()
        assert tok is not None
        raise ExprError(f"unexpected {tok[1]!r} at column {tok[2]}")
    if _depth(ast) > MAX_DEPTH:
        raise ExprError(f"nested deeper than {MAX_DEPTH} levels (a chain of operators counts one level per operator)")
    return ast


def _depth(ast: Node) -> int:
    """Depth of the tree, without recursion (the tree may be deeper than the recursion limit)."""
    deepest, stack = 0, [(ast, 1)]
    while stack:
        node, d = stack.pop()
        deepest = max(deepest, d)
        if isinstance(node, Neg):
            stack.append((node.arg, d + 1))
        elif isinstance(node, Bin):
            stack += [(node.left, d + 1), (node.right, d + 1)]
        elif isinstance(node, Call):
            stack += [(a, d + 1) for a in node.args]
    return deepest
