"""Disturbance expressions: a small sandboxed language of t, checked on its syntax tree, evaluated in numpy.

A channel of ``[disturbances.<vehicle or all>]`` is a number, an expression of t [s] (a string), or a
list of segments ``{until = .., expr = ..}``. :func:`check_expression` admits only numbers, ``t``,
``pi``, + - * / ** (unary + -), the functions of :data:`EXPR_FUNCTIONS` and one comparison at a time,
in an expression of at most :data:`MAX_EXPR_CHARS` characters nested at most :data:`MAX_EXPR_DEPTH`
deep; :func:`evaluate_disturbance` evaluates a channel at the times of an array (simpleeval with the
operators and functions below, nothing else reachable), :func:`grid_chunks` cuts a run's time grid
into pieces so that no evaluation holds more than :data:`GRID_CHUNK` points at once.
"""

from __future__ import annotations

import ast
import math
import operator
from collections.abc import Iterator
from typing import Any

import numpy as np

from orchestrator.common import close_matches

EXPR_FUNCTIONS: dict[str, Any] = {
    "sin": np.sin,
    "cos": np.cos,
    "exp": np.exp,
    "sqrt": np.sqrt,
    "abs": np.abs,
    "where": np.where,
}
"""The functions an expression may call (vectorised over the time grid)."""
EXPR_NAMES = ("t", "pi")
MAX_EXPR_CHARS = 10_000
"""An expression is at most this many characters long."""
MAX_EXPR_DEPTH = 200
"""An expression's syntax tree is at most this deep (a chain of n operators or signs is n deep)."""
MAX_EXPR_PROBLEMS = 5
"""At most this many problems of one expression are listed (then how many more there are)."""
MAX_INT_POWER_BITS = 1024
"""An integer power ``a ** b`` whose exact result would need more bits is infinite (as in floating
point) instead of being computed exactly: ``9**9**9`` is inf, found at once and reported."""
GRID_CHUNK = 65_536
"""Points of the time grid evaluated at once (the grid of a long run is evaluated piece by piece)."""

_EXPR_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}
_EXPR_CMPOPS = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">="}
_OPERATION_NODES = (ast.BinOp, ast.UnaryOp, ast.Call, ast.Compare)


def bounded_power(a: Any, b: Any) -> Any:
    """``a ** b`` as Python and numpy compute it, except an integer power too large to be computed
    exactly in bounded time and memory (more than MAX_INT_POWER_BITS bits): that is +-inf."""
    if type(a) is int and type(b) is int and b > 0 and abs(a) > 1:
        if b * math.log2(abs(a)) > MAX_INT_POWER_BITS:
            return -math.inf if a < 0 and b % 2 else math.inf
    return operator.pow(a, b)


_EXPR_OPERATORS = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: bounded_power,
    ast.USub: operator.neg,
    ast.UAdd: operator.pos,
    ast.Lt: operator.lt,
    ast.LtE: operator.le,
    ast.Gt: operator.gt,
    ast.GtE: operator.ge,
}


def _parse(expr: str) -> tuple[ast.Expression | None, str | None]:
    """(the syntax tree, None), or (None, why the text is not an allowed expression)."""
    if len(expr) > MAX_EXPR_CHARS:
        return None, f"is too long ({len(expr)} characters; at most {MAX_EXPR_CHARS})"
    try:
        tree = ast.parse(expr.strip(), mode="eval")
    except SyntaxError as exc:
        return None, f"is not an expression ({exc.msg})"
    except (RecursionError, MemoryError):  # the parser's own nesting limit
        return None, f"is nested too deeply (at most {MAX_EXPR_DEPTH} levels of operators, signs, calls)"
    except ValueError as exc:  # e.g. an integer literal too long to convert
        return None, f"is not an expression ({exc})"
    depth = expression_depth(tree)
    if depth > MAX_EXPR_DEPTH:
        return None, f"is nested too deeply ({depth} levels; at most {MAX_EXPR_DEPTH})"
    return tree, None


def expression_depth(tree: ast.AST) -> int:
    """The depth of a syntax tree (computed without recursion)."""
    deepest, stack = 0, [(tree, 1)]
    while stack:
        node, depth = stack.pop()
        deepest = max(deepest, depth)
        stack.extend((child, depth + 1) for child in ast.iter_child_nodes(node))
    return deepest


def expression_operations(expr: str) -> int:
    """The operations of an allowed expression (operators, calls, comparisons): what one evaluation
    at one time point costs, for the load-time budget; 0 for an expression that does not parse."""
    tree, _ = _parse(expr)
    return 0 if tree is None else sum(isinstance(n, _OPERATION_NODES) for n in ast.walk(tree))


def _node_problem(node: ast.AST) -> str | None:
    """The problem of one node of the syntax tree (None when it is allowed)."""
    if isinstance(node, ast.Expression | ast.Load | ast.operator | ast.unaryop | ast.cmpop):
        return None
    if isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, int | float):
            return f"constant {node.value!r} is not a number"
        return None
    if isinstance(node, ast.Name):
        if node.id not in EXPR_NAMES and node.id not in EXPR_FUNCTIONS:
            name = node.id if len(node.id) <= 40 else node.id[:37] + "..."
            close = close_matches(name, [*EXPR_NAMES, *EXPR_FUNCTIONS], n=3)
            hint = f" (did you mean {', '.join(close)}?)" if close else ""
            return f"unknown name {name!r}{hint}"
        return None
    if isinstance(node, ast.BinOp):
        return None if type(node.op) in _EXPR_BINOPS else f"operator {type(node.op).__name__} is not allowed"
    if isinstance(node, ast.UnaryOp):
        if isinstance(node.op, ast.USub | ast.UAdd):
            return None
        return f"operator {type(node.op).__name__} is not allowed"
    if isinstance(node, ast.Compare):
        if len(node.ops) != 1 or type(node.ops[0]) not in _EXPR_CMPOPS:
            return "only one comparison < <= > >= at a time is allowed"
        return None
    if isinstance(node, ast.Call):
        if not isinstance(node.func, ast.Name) or node.func.id not in EXPR_FUNCTIONS:
            return f"call of {ast.unparse(node.func)[:40]!r} is not allowed"  # depth bounded: parsed
        if node.keywords:
            return f"{node.func.id}() takes no keyword arguments"
        want = 3 if node.func.id == "where" else 1
        if len(node.args) != want:
            return f"{node.func.id}() takes {want} argument(s), got {len(node.args)}"
        return None
    return f"{type(node).__name__} is not allowed"


def check_expression(expr: str) -> list[str]:
    """Problems of one disturbance expression (empty when it is allowed).

    Allowed: numbers, ``t`` [s], ``pi``, + - * / ** (unary + -), sin cos exp sqrt abs, one comparison
    < <= > >= (for ``where(cond, a, b)``), parentheses; at most MAX_EXPR_CHARS characters, at most
    MAX_EXPR_DEPTH deep. The first MAX_EXPR_PROBLEMS distinct problems are listed.
    """
    tree, why = _parse(expr)
    if tree is None:
        return [why or "is not an expression"]
    problems: list[str] = []
    called = {id(n.func) for n in ast.walk(tree) if isinstance(n, ast.Call)}
    for node in ast.walk(tree):
        problem = _node_problem(node)
        if problem is None and isinstance(node, ast.Name) and node.id in EXPR_FUNCTIONS:
            if id(node) not in called:
                problem = f"function {node.id!r} used as a value"
        if problem is not None and problem not in problems:
            problems.append(problem)
    if len(problems) > MAX_EXPR_PROBLEMS:
        more = len(problems) - MAX_EXPR_PROBLEMS
        problems = [*problems[:MAX_EXPR_PROBLEMS], f"and {more} more problem(s)"]
    return problems


def evaluate_expression(expr: str, t: np.ndarray) -> np.ndarray:
    """One expression (already checked by :func:`check_expression`) at the times t [s]: an array
    of t's shape (floating-point warnings silenced: a non-finite value is the caller's to report)."""
    from simpleeval import SimpleEval  # loaded only when a scenario has an expression

    evaluator = SimpleEval(operators=_EXPR_OPERATORS, functions=EXPR_FUNCTIONS, names={"t": t, "pi": math.pi})
    with np.errstate(all="ignore"):
        value = evaluator.eval(expr.strip())
    if np.iscomplexobj(value):  # e.g. (-8)**(1/3): Python's power of a negative number is complex
        raise ValueError(
            "its value is a complex number (a negative number to a fractional power?); valid: a real "
            "expression, e.g. -(8**(1/3)) for the real cube root of -8"
        )
    return np.broadcast_to(np.asarray(value, dtype=float), t.shape).astype(float)


def evaluate_disturbance(spec: Any, t: np.ndarray) -> np.ndarray:
    """Evaluate one channel's spec (number, expression, or list of {until, expr} segments) at times t [s].
    After a last segment that has an ``until`` the channel is 0."""
    if isinstance(spec, int | float):
        return np.full(t.shape, float(spec))
    if isinstance(spec, str):
        return evaluate_expression(spec, t)
    out = np.zeros(t.shape)  # 0 past the last until, where the last segment has one
    lower = -math.inf
    for seg in spec:
        upper = float(seg.get("until", math.inf))
        mask = (t >= lower) & (t < upper)
        out[mask] = evaluate_disturbance(seg["expr"], t[mask])
        lower = upper
    return out


def grid_chunks(steps: int, h: float, chunk: int | None = None) -> Iterator[tuple[int, np.ndarray]]:
    """The time grid t_k = k h, k = 0..steps-1, in pieces of at most ``chunk`` points (default
    GRID_CHUNK): (k0, the times t_k0 ...). The same values as ``np.arange(steps, dtype=float) * h``
    sliced."""
    chunk = chunk or GRID_CHUNK
    for k0 in range(0, steps, chunk):
        yield k0, np.arange(k0, min(k0 + chunk, steps), dtype=float) * h
