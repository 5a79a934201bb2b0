"""Disturbance expressions: a small sandboxed language of t, checked on its syntax tree, evaluated in numpy.

A channel of ``[disturbances.<vehicle or all>]`` is a number, an expression of t [s] (a string), or a
list of segments ``{until = .., expr = ..}``. :func:`check_expression` admits only numbers, ``t``,
``pi``, + - * / ** (unary + -), the functions of :data:`EXPR_FUNCTIONS` and one comparison at a time;
:func:`evaluate_disturbance` evaluates a channel over a whole time grid at once (simpleeval with the
operators and functions below, nothing else reachable).
"""

from __future__ import annotations

import ast
import math
import operator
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
_EXPR_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}
_EXPR_CMPOPS = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">="}
_EXPR_OPERATORS = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: operator.pow,
    ast.USub: operator.neg,
    ast.UAdd: operator.pos,
    ast.Lt: operator.lt,
    ast.LtE: operator.le,
    ast.Gt: operator.gt,
    ast.GtE: operator.ge,
}


def check_expression(expr: str) -> list[str]:
    """Problems of one disturbance expression (empty when it is allowed).

    Allowed: numbers, ``t`` [s], ``pi``, + - * / ** (unary + -), sin cos exp sqrt abs, one comparison
    < <= > >= (for ``where(cond, a, b)``), parentheses.
    """
    try:
        tree = ast.parse(expr.strip(), mode="eval")
    except SyntaxError as exc:
        return [f"is not an expression ({exc.msg})"]
    problems: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Expression | ast.Load):
            continue
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, int | float):
                problems.append(f"constant {node.value!r} is not a number")
        elif isinstance(node, ast.Name):
            if node.id not in EXPR_NAMES and node.id not in EXPR_FUNCTIONS:
                close = close_matches(node.id, [*EXPR_NAMES, *EXPR_FUNCTIONS], n=3)
                hint = f" (did you mean {', '.join(close)}?)" if close else ""
                problems.append(f"unknown name {node.id!r}{hint}")
        elif isinstance(node, ast.BinOp):
            if type(node.op) not in _EXPR_BINOPS:
                problems.append(f"operator {type(node.op).__name__} is not allowed")
        elif isinstance(node, ast.UnaryOp):
            if not isinstance(node.op, ast.USub | ast.UAdd):
                problems.append(f"operator {type(node.op).__name__} is not allowed")
        elif isinstance(node, ast.Compare):
            if len(node.ops) != 1 or type(node.ops[0]) not in _EXPR_CMPOPS:
                problems.append("only one comparison < <= > >= at a time is allowed")
        elif isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name) or node.func.id not in EXPR_FUNCTIONS:
                problems.append(f"call of {ast.unparse(node.func)!r} is not allowed")
            elif node.keywords:
                problems.append(f"{node.func.id}() takes no keyword arguments")
            else:
                want = 3 if node.func.id == "where" else 1
                if len(node.args) != want:
                    problems.append(f"{node.func.id}() takes {want} argument(s), got {len(node.args)}")
        elif isinstance(node, ast.operator | ast.unaryop | ast.cmpop):
            continue
        else:
            problems.append(f"{type(node).__name__} is not allowed")
    for node in ast.walk(tree):
        if isinstance(node, ast.Name) and node.id in EXPR_FUNCTIONS:
            parent_ok = any(isinstance(p, ast.Call) and p.func is node for p in ast.walk(tree))
            if not parent_ok:
                problems.append(f"function {node.id!r} used as a value")
    return problems


def evaluate_expression(expr: str, t: np.ndarray) -> np.ndarray:
    """One expression (already checked by :func:`check_expression`) at the times t [s]: an array
    of t's shape (floating-point warnings silenced: a non-finite value is the caller's to report)."""
    from simpleeval import SimpleEval  # loaded only when a scenario has an expression

    evaluator = SimpleEval(operators=_EXPR_OPERATORS, functions=EXPR_FUNCTIONS, names={"t": t, "pi": math.pi})
    with np.errstate(all="ignore"):
        value = evaluator.eval(expr.strip())
    return np.broadcast_to(np.asarray(value, dtype=float), t.shape).astype(float)


def evaluate_disturbance(spec: Any, t: np.ndarray) -> np.ndarray:
    """Evaluate one channel's spec (number, expression, or list of {until, expr} segments) at times t [s]."""
    if isinstance(spec, int | float):
        return np.full(t.shape, float(spec))
    if isinstance(spec, str):
        return evaluate_expression(spec, t)
    out = np.empty(t.shape)
    lower = -math.inf
    for seg in spec:
        upper = float(seg.get("until", math.inf))
        mask = (t >= lower) & (t < upper)
        out[mask] = evaluate_disturbance(seg["expr"], t[mask])
        lower = upper
    return out
