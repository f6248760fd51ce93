"""Formula strings to SymPy expressions without evaluating them.

Formula files (``check-derivation --formulas``) and ``generated/derivation.json`` come from
the user, so their strings are untrusted: ``sympify``/``parse_expr`` would run them as Python
(``__import__('os').system(...)`` included). Here each string goes through
``ast.parse(mode="eval")`` only, then a whitelist walk that builds the SymPy expression itself,
node by node; nothing else of Python is reachable. Two grammars:

* :func:`parse_formula` -- the infix formulas a person writes (``printed``, ``derived``):
  numbers, the symbols the caller allows, ``+ - * / **``, unary ``-``/``+``, parentheses, and
  calls of :data:`FUNCTIONS`; the constant ``pi``.
* :func:`parse_srepr` -- SymPy's ``srepr`` form that ``make codegen`` writes into
  ``derivation.json``: ``Symbol('name', real=True, ...)``, ``Integer(n)``, ``Rational(p, q)``,
  ``Float('x', precision=n)``, ``Add``, ``Mul``, ``Pow``, the functions of :data:`FUNCTIONS`
  and the constants ``pi``, ``E``.

Sizes are bounded (characters, AST nodes, depth, digits, exponents, and the bit length of any
number SymPy computes exactly), so a short string such as ``9**9**9`` is refused at once
instead of hanging. A refusal raises :class:`~vgt_sym.errors.UnsafeExpressionError` for
anything outside the whitelist (an unknown name included), its base
:class:`~vgt_sym.errors.FormulaFileError` for a string that is not a formula, too large, or
SymPy cannot combine (a wrong number of arguments, a 3x3 plus a 3x1), or the ``error`` class
the caller passes; the message names where (``where``), the offending token, and what is
allowed.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

import sympy as sp

from .errors import FormulaFileError, UnsafeExpressionError, VgtError

# name -> (SymPy function, allowed numbers of arguments)
FUNCTIONS: Mapping[str, tuple[Callable, tuple[int, ...]]] = MappingProxyType({
    "sin": (sp.sin, (1,)), "cos": (sp.cos, (1,)), "tan": (sp.tan, (1,)),
    "cot": (sp.cot, (1,)), "sec": (sp.sec, (1,)), "csc": (sp.csc, (1,)),
    "asin": (sp.asin, (1,)), "acos": (sp.acos, (1,)), "atan": (sp.atan, (1,)),
    "acot": (sp.acot, (1,)), "atan2": (sp.atan2, (2,)),
    "sinh": (sp.sinh, (1,)), "cosh": (sp.cosh, (1,)), "tanh": (sp.tanh, (1,)),
    "exp": (sp.exp, (1,)), "log": (sp.log, (1, 2)), "sqrt": (sp.sqrt, (1,)),
    "Abs": (sp.Abs, (1,)), "sign": (sp.sign, (1,)),
})
FORMULA_CONSTANTS: Mapping[str, sp.Expr] = MappingProxyType({"pi": sp.pi})
SREPR_CONSTANTS: Mapping[str, sp.Expr] = MappingProxyType({"pi": sp.pi, "E": sp.E})
# Assumptions that make codegen puts on its symbols (and their usual relatives).
ASSUMPTIONS = frozenset({"real", "positive", "nonnegative", "negative", "nonpositive",
                         "nonzero", "integer", "finite", "extended_real"})


@dataclass(frozen=True)
class Limits:
    """Size bounds of one string: beyond any of them it is refused before SymPy sees it."""

    chars: int
    nodes: int
    depth: int
    digits: int  # of one integer literal
    exponent: int  # |p| and q of a numeric exponent p/q
    bits: int = 4096  # of any exact number built (so every step of the arithmetic is cheap)
    precision: int = 1000  # bits of a Float('x', precision=n)


# A printed formula is a line of a paper; derivation.json holds codegen's expressions (today
# at most 9 k characters and depth 11: the mass-matrix entries).
FORMULA_LIMITS = Limits(chars=2000, nodes=1000, depth=100, digits=30, exponent=100)
SREPR_LIMITS = Limits(chars=1_000_000, nodes=500_000, depth=200, digits=100, exponent=100)

_IDENT = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")
_DECIMAL = re.compile(r"(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?\Z")
_SREPR_HEADS = ("Symbol", "Integer", "Rational", "Float", "Add", "Mul", "Pow")
_BINOPS = MappingProxyType({ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/",
                            ast.Pow: "**"})


class _Refused(Exception):
    """Internal: why a string is refused; turned into the caller's error with its ``where``."""

    def __init__(self, problem: str, unsafe: bool):
        super().__init__(problem)
        self.problem = problem
        self.unsafe = unsafe


def _short(s: str) -> str:
    return s if len(s) <= 40 else s[:37] + "..."


def _show(text: str, node: ast.AST) -> str:
    return repr(_short(ast.get_source_segment(text, node) or type(node).__name__))


def _unsafe(text: str, node: ast.AST, what: str) -> _Refused:
    token = repr("." + node.attr) if isinstance(node, ast.Attribute) else _show(text, node)
    return _Refused(f"{token} is not allowed ({what})", unsafe=True)


def _culprit(node: ast.AST, allowed) -> ast.AST:
    """The token to report inside a refused ``node``: its first foreign name, else its
    innermost attribute or subscript, else ``node`` itself."""
    bad = [n for n in ast.walk(node)
           if (isinstance(n, ast.Name) and n.id not in allowed)
           or isinstance(n, ast.Attribute | ast.Subscript | ast.Lambda)]
    return min(bad, key=lambda n: (not isinstance(n, ast.Name), n.lineno, n.col_offset,
                                   n.end_col_offset), default=node)


def _parse(text: str, limits: Limits) -> ast.Expression:
    """The bounded syntax tree of ``text`` (already stripped; offsets refer to it)."""
    if len(text) > limits.chars:
        raise _Refused(f"is {len(text)} characters long (at most {limits.chars})", unsafe=False)
    if not text:
        raise _Refused("is empty", unsafe=False)
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as exc:
        col = f" at column {exc.offset}" if exc.offset else ""
        raise _Refused(f"is not a formula: {exc.msg}{col}", unsafe=False) from None
    except (ValueError, MemoryError, RecursionError) as exc:  # e.g. too many digits, nesting
        raise _Refused(f"is not a formula: {exc}", unsafe=False) from None
    # Bound the tree before walking it recursively (and before SymPy works on it).
    count, stack = 0, [(tree, 1)]
    while stack:
        node, depth = stack.pop()
        count += 1
        if count > limits.nodes:
            raise _Refused(f"has more than {limits.nodes} syntax nodes", unsafe=False)
        if depth > limits.depth:
            raise _Refused(f"is nested more than {limits.depth} levels deep", unsafe=False)
        stack.extend((c, depth + 1) for c in ast.iter_child_nodes(node))
    return tree


def _check_number(value, limits: Limits) -> None:
    if isinstance(value, sp.Rational):
        bits = max(int(value.p).bit_length(), int(value.q).bit_length())
        if bits > limits.bits:
            raise _Refused(f"computes a number of {bits} bits (at most {limits.bits})",
                           unsafe=False)


def _power(base, exp, limits: Limits, token: str):
    """``base**exp`` with the exponent and the size of an exact numeric result bounded."""
    if exp.is_Number:
        if not exp.is_finite or abs(exp) > limits.exponent or (
                isinstance(exp, sp.Rational) and exp.q > limits.exponent):
            raise _Refused(f"{token}: the exponent {_short(str(exp))} is too large (|exponent| <= "
                           f"{limits.exponent})", unsafe=False)
        if isinstance(base, sp.Rational) and isinstance(exp, sp.Rational):
            bits = max(int(base.p).bit_length(), int(base.q).bit_length()) * abs(int(exp.p))
            if bits > limits.bits:
                raise _Refused(f"{token}: the power would have about {bits} bits (at most "
                               f"{limits.bits})", unsafe=False)
    out = base**exp
    if isinstance(out, sp.Pow) and out.exp.is_Number and abs(out.exp) > limits.exponent:
        raise _Refused(f"{token}: the combined exponent {_short(str(out.exp))} is too large "
                       f"(|exponent| <= {limits.exponent})", unsafe=False)
    return out


class _FormulaBuilder:
    """The infix grammar: numbers, allowed names, + - * / **, unary -/+, whitelisted calls."""

    def __init__(self, text: str, symbols: Mapping[str, object], limits: Limits):
        self.text, self.symbols, self.limits = text, symbols, limits

    def build(self, node: ast.AST):
        text = self.text
        if isinstance(node, ast.Expression):
            return self.build(node.body)
        if isinstance(node, ast.BinOp):
            op = _BINOPS.get(type(node.op))
            if op is None:
                hint = "; write powers as **" if isinstance(node.op, ast.BitXor) else ""
                raise _unsafe(text, node, f"the operator of this expression{hint}; only "
                              "+ - * / ** are")
            left, right = self.build(node.left), self.build(node.right)
            if op == "**":
                return _power(left, right, self.limits, _show(text, node))
            out = {"+": lambda: left + right, "-": lambda: left - right,
                   "*": lambda: left * right, "/": lambda: left / right}[op]()
            _check_number(out, self.limits)
            return out
        if isinstance(node, ast.UnaryOp):
            if isinstance(node.op, ast.USub):
                return -self.build(node.operand)
            if isinstance(node.op, ast.UAdd):
                return +self.build(node.operand)
            raise _unsafe(text, node, "only unary - and + are allowed")
        if isinstance(node, ast.Constant):
            return self.number(node)
        if isinstance(node, ast.Name):
            return self.name(node)
        if isinstance(node, ast.Call):
            return self.call(node)
        if isinstance(node, ast.Lambda):
            raise _unsafe(text, node, "lambda is not allowed")
        if isinstance(node, ast.Attribute | ast.Subscript):
            allowed = {*self.symbols, *FORMULA_CONSTANTS, *FUNCTIONS}
            raise _unsafe(text, _culprit(node, allowed), "a formula has no attribute access "
                          "or subscripts: only numbers, symbols, + - * / ** and functions")
        kind = type(node).__name__
        raise _unsafe(text, node, f"{kind} is not part of a formula: only numbers, symbols, "
                      "+ - * / **, parentheses and function calls are")

    def number(self, node: ast.Constant):
        value = node.value
        seg = ast.get_source_segment(self.text, node) or ""
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise _unsafe(self.text, node, f"a {type(value).__name__} constant; only decimal "
                          "numbers are")
        if not _DECIMAL.match(seg):
            raise _unsafe(self.text, node, "write numbers in plain decimal (no _, 0x, j)")
        if len(seg) > self.limits.digits:
            raise _Refused(f"the number {_show(self.text, node)} has more than "
                           f"{self.limits.digits} digits", unsafe=False)
        # sympify makes Integer / Float('text') of the literal: the same here
        return sp.Integer(value) if isinstance(value, int) else sp.Float(seg)

    def name(self, node: ast.Name):
        name = node.id
        if name in self.symbols:
            return self.symbols[name]
        if name in FORMULA_CONSTANTS:
            return FORMULA_CONSTANTS[name]
        if name.startswith("_"):
            raise _unsafe(self.text, node, "not a symbol of this formula")
        if name in FUNCTIONS:
            raise _Refused(f"{name!r} is a function: call it, e.g. {name}(x)", unsafe=False)
        raise _Refused(f"unknown symbol {name!r} is not allowed; the symbols are "
                       f"{' '.join(self.symbols)} (and pi)", unsafe=True)

    def call(self, node: ast.Call):
        func = node.func
        if not isinstance(func, ast.Name):
            self.build(func)  # raises for attributes, lambdas, ...: the precise token
            raise _unsafe(self.text, func, "only named functions can be called")
        if func.id not in FUNCTIONS:
            raise _unsafe(self.text, func, "not a whitelisted function; the functions are "
                          + " ".join(FUNCTIONS))
        if node.keywords:
            raise _unsafe(self.text, node.keywords[0], "keyword arguments are not allowed")
        fn, arities = FUNCTIONS[func.id]
        for a in node.args:
            if isinstance(a, ast.Starred):
                raise _unsafe(self.text, a, "* arguments are not allowed")
        if len(node.args) not in arities:
            raise _Refused(f"{func.id} takes {' or '.join(map(str, arities))} argument(s), "
                           f"not {len(node.args)}", unsafe=False)
        return fn(*[self.build(a) for a in node.args])


class _SreprBuilder:
    """SymPy's srepr grammar as make codegen writes it (see the module docstring)."""

    def __init__(self, text: str, limits: Limits):
        self.text, self.limits = text, limits

    def build(self, node: ast.AST):
        text = self.text
        if isinstance(node, ast.Expression):
            return self.build(node.body)
        if isinstance(node, ast.Name) and node.id in SREPR_CONSTANTS:
            return SREPR_CONSTANTS[node.id]
        if not isinstance(node, ast.Call) or not isinstance(node.func, ast.Name):
            raise _unsafe(text, self.culprit(node), "srepr holds only calls of Symbol, "
                          "Integer, Rational, Float, Add, Mul, Pow and the functions "
                          + " ".join(FUNCTIONS))
        head, args, kws = node.func.id, node.args, node.keywords
        if head == "Symbol":
            return self.symbol(node)
        if head == "Float":
            return self.float(node)
        if kws:
            raise _unsafe(text, kws[0], f"keyword arguments of {head}")
        if head == "Integer":
            self.arity(node, 1)
            return sp.Integer(self.int_literal(args[0]))
        if head == "Rational":
            self.arity(node, 2)
            p, q = self.int_literal(args[0]), self.int_literal(args[1])
            if q == 0:
                raise _Refused(f"{_show(text, node)} divides by zero", unsafe=False)
            out = sp.Rational(p, q)
            _check_number(out, self.limits)
            return out
        if head in ("Add", "Mul"):
            parts = [self.build(a) for a in args]
            out = sp.Add(*parts) if head == "Add" else sp.Mul(*parts)
            _check_number(out, self.limits)
            return out
        if head == "Pow":
            self.arity(node, 2)
            return _power(self.build(args[0]), self.build(args[1]), self.limits,
                          _show(text, node))
        if head in FUNCTIONS:
            fn, arities = FUNCTIONS[head]
            if len(args) not in arities:
                raise _Refused(f"{_show(text, node)}: {head} takes "
                               f"{' or '.join(map(str, arities))} argument(s)", unsafe=False)
            return fn(*[self.build(a) for a in args])
        raise _unsafe(text, node.func, "not a SymPy class or function of the srepr whitelist: "
                      + " ".join((*_SREPR_HEADS, *FUNCTIONS)))

    def culprit(self, node: ast.AST) -> ast.AST:
        return _culprit(node, {*FUNCTIONS, *SREPR_CONSTANTS, *_SREPR_HEADS})

    def arity(self, node: ast.Call, n: int) -> None:
        if len(node.args) != n or any(isinstance(a, ast.Starred) for a in node.args):
            raise _Refused(f"{_show(self.text, node)} must have {n} argument(s)", unsafe=False)

    def int_literal(self, node: ast.AST) -> int:
        neg = isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub)
        inner = node.operand if neg else node
        if not (isinstance(inner, ast.Constant) and type(inner.value) is int):
            raise _unsafe(self.text, node, "an integer literal is expected here")
        if len(str(inner.value)) > self.limits.digits:
            raise _Refused(f"an integer of more than {self.limits.digits} digits", unsafe=False)
        return -inner.value if neg else inner.value

    def float(self, node: ast.Call):
        """``Float('x')`` or ``Float('x', precision=n)``, as srepr writes a SymPy Float."""
        self.arity(node, 1)
        lit = node.args[0]
        if not (isinstance(lit, ast.Constant) and isinstance(lit.value, str)):
            raise _unsafe(self.text, lit, "Float takes a decimal string")
        s = lit.value
        if not _DECIMAL.match(s[1:] if s[:1] == "-" else s) or len(s) > 2 * self.limits.digits:
            raise _unsafe(self.text, lit, "not a decimal number")
        kwargs = {}
        for kw in node.keywords:
            v = kw.value
            if kw.arg != "precision" or not (isinstance(v, ast.Constant)
                                             and type(v.value) is int):
                raise _unsafe(self.text, kw, "Float takes only precision=<int>")
            if not 1 <= v.value <= self.limits.precision:
                raise _Refused(f"Float precision {v.value} is outside 1..{self.limits.precision}",
                               unsafe=False)
            kwargs["precision"] = v.value
        return sp.Float(s, **kwargs)

    def symbol(self, node: ast.Call):
        if len(node.args) != 1 or not (isinstance(node.args[0], ast.Constant)
                                       and isinstance(node.args[0].value, str)):
            raise _unsafe(self.text, node, "Symbol takes one string, its name")
        name = node.args[0].value
        if not _IDENT.match(name) or len(name) > 100:
            raise _unsafe(self.text, node.args[0], "a symbol name must be a plain identifier")
        assumptions = {}
        for kw in node.keywords:
            if kw.arg not in ASSUMPTIONS or not (isinstance(kw.value, ast.Constant)
                                                 and isinstance(kw.value.value, bool)):
                raise _unsafe(self.text, kw, "Symbol assumptions are "
                              + ", ".join(sorted(ASSUMPTIONS)) + " = True/False")
            assumptions[kw.arg] = kw.value.value
        return sp.Symbol(name, **assumptions)


def _wrap(exc: _Refused, where: str, error: type[VgtError] | None) -> VgtError:
    cls = error or (UnsafeExpressionError if exc.unsafe else FormulaFileError)
    tail = " (nothing in it was evaluated)" if exc.unsafe else ""
    return cls(f"{where}: {exc.problem}{tail}")


def _run(builder, text, limits: Limits, where: str, error: type[VgtError] | None):
    try:
        if not isinstance(text, str):
            raise _Refused(f"must be a string, not {type(text).__name__}", unsafe=False)
        text = text.strip()
        return builder(text, limits).build(_parse(text, limits))
    except _Refused as exc:
        raise _wrap(exc, where, error) from None
    except VgtError:
        raise
    except (RecursionError, MemoryError, OverflowError) as exc:
        raise _wrap(_Refused(f"is too large to build ({type(exc).__name__})", False), where,
                    error) from None
    except (TypeError, ValueError, ArithmeticError, AttributeError, sp.ShapeError) as exc:
        # SymPy refused to combine the (whitelisted) parts, e.g. a 3x3 matrix plus a vector
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise _wrap(_Refused(f"is not a valid expression: {msg}", False), where, error) \
            from None


def parse_formula(text, symbols: Mapping[str, object], where: str,
                  limits: Limits = FORMULA_LIMITS):
    """The SymPy expression of an infix formula string, built without evaluating it.

    ``symbols`` maps each allowed name to its SymPy object (``Symbol`` or ``MatrixSymbol``);
    ``where`` prefixes every error message (e.g. ``"f.toml: formula 'Eq5' (printed)"``).
    Raises :class:`UnsafeExpressionError` or :class:`FormulaFileError`.
    """
    return _run(lambda t, lim: _FormulaBuilder(t, symbols, lim), text, limits, where, None)


def parse_srepr(text, where: str, error: type[VgtError] | None = None,
                limits: Limits = SREPR_LIMITS):
    """The SymPy expression of a ``sympy.srepr`` string, built without evaluating it.

    ``error``: the class raised on refusal (default: :class:`UnsafeExpressionError` for a
    construct outside the whitelist, :class:`FormulaFileError` otherwise).
    """
    return _run(_SreprBuilder, text, limits, where, error)


__all__ = ("FUNCTIONS", "Limits", "FORMULA_LIMITS", "SREPR_LIMITS", "parse_formula",
           "parse_srepr")
