"""Numbers written as simple expressions (``pi/4``, ``30*deg``), evaluated safely."""

from __future__ import annotations

import ast
import math
from collections.abc import Callable

from ..errors import list_choices
from .limits import MAX_EXPRESSION_LENGTH, MAX_POWER_BASE, MAX_POWER_EXPONENT, limit_name, quote

# -- numbers as expressions ----------------------------------------------------------------

_CONSTANTS = {"pi": math.pi, "tau": math.tau, "e": math.e, "deg": math.pi / 180.0}
_FUNCTIONS: dict[str, Callable[[float], float]] = {"sqrt": math.sqrt, "sin": math.sin, "cos": math.cos}
_BINARY = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a**b,
}


def evaluate_expression(text: str) -> float:
    """Evaluate a small arithmetic expression such as ``"pi/4"`` or ``"30*deg"``.

    Every constant is read as a float, so no step can build a huge integer;
    the text's length (Python's parser recurses once per operator) and the
    operands of ``**`` are bounded (:mod:`.limits`), so nothing here can take
    long or exhaust the stack or the memory.

    Raises:
        ValueError: anything but numbers, ``pi tau e deg``, ``sqrt sin cos``,
            ``+ - * / **`` and parentheses, a text longer than
            ``MAX_EXPRESSION_LENGTH``, or a result that is not a finite number.
    """
    text = text.strip()
    if len(text) > MAX_EXPRESSION_LENGTH:
        raise ValueError(
            f"{quote(text)} is longer than the limit of {MAX_EXPRESSION_LENGTH} characters for an expression "
            f"({limit_name('MAX_EXPRESSION_LENGTH')})"
        )
    shown = quote(text)
    try:
        tree = ast.parse(text, mode="eval")
    except (SyntaxError, ValueError, RecursionError, MemoryError):  # ValueError: e.g. a null character
        raise ValueError(f"{shown} is not a number or an arithmetic expression") from None

    def value(node: ast.AST) -> float:
        if isinstance(node, ast.Constant) and type(node.value) in (int, float):
            return float(node.value)
        if isinstance(node, ast.Name) and node.id in _CONSTANTS:
            return _CONSTANTS[node.id]
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.UAdd, ast.USub)):
            operand = value(node.operand)
            return -operand if isinstance(node.op, ast.USub) else operand
        if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
            left, right = value(node.left), value(node.right)
            if isinstance(node.op, ast.Pow) and (abs(right) > MAX_POWER_EXPONENT or abs(left) > MAX_POWER_BASE):
                raise ValueError(
                    f"{shown}: power out of range (|base| <= {MAX_POWER_BASE:g}, |exponent| <= {MAX_POWER_EXPONENT:g}; "
                    f"{limit_name('MAX_POWER_BASE')}, {limit_name('MAX_POWER_EXPONENT')})"
                )
            return _BINARY[type(node.op)](left, right)
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id in _FUNCTIONS
            and len(node.args) == 1
            and not node.keywords
        ):
            argument = value(node.args[0])
            try:
                return _FUNCTIONS[node.func.id](argument)
            except ValueError as error:  # sqrt(-1): "math domain error", said of the expression
                raise ValueError(f"{shown} cannot be evaluated: {error}") from None
        if isinstance(node, ast.Name):
            raise ValueError(
                f"unknown name {node.id!r} in {shown}; known names: {list_choices(_CONSTANTS)}, "
                f"functions: {list_choices(_FUNCTIONS)}"
            )
        raise ValueError(f"{shown} is not a number or an arithmetic expression")

    try:
        result = value(tree.body)
    except (ZeroDivisionError, OverflowError, TypeError) as error:
        raise ValueError(f"{shown} cannot be evaluated: {error}") from None
    if isinstance(result, complex) or not math.isfinite(result):
        raise ValueError(f"{shown} does not evaluate to a finite real number")
    return result


