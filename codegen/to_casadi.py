"""Translate SymPy expressions into CasADi SX graphs, and count what the graphs cost.

The translation walks each SymPy tree once, with a memo on structurally equal subtrees, so a
subexpression that occurs many times becomes one SX node; CasADi's own ``cse`` pass then merges
what remains when the functions are built.
"""

from __future__ import annotations

from collections.abc import Mapping

import casadi as ca
import sympy as sp

_UNARY = {
    sp.sin: ca.sin,
    sp.cos: ca.cos,
    sp.tan: ca.tan,
    sp.acos: ca.acos,
    sp.asin: ca.asin,
    sp.atan: ca.atan,
    sp.exp: ca.exp,
    sp.log: ca.log,
    sp.Abs: ca.fabs,
}


class SympyToCasadi:
    """Converter with an environment mapping SymPy symbols to SX expressions (or numbers)."""

    def __init__(self, env: Mapping[sp.Symbol, object]):
        self.env = dict(env)
        self._memo: dict[sp.Basic, ca.SX] = {}

    def bind(self, symbol: sp.Symbol, value) -> None:
        """Bind ``symbol`` (a stage placeholder) to an SX expression built earlier."""
        self.env[symbol] = value

    def matrix(self, m: sp.MatrixBase) -> ca.SX:
        out = ca.SX(m.rows, m.cols)
        for i in range(m.rows):
            for j in range(m.cols):
                out[i, j] = self(m[i, j])
        return out

    def __call__(self, ex: sp.Basic) -> ca.SX:
        hit = self._memo.get(ex)
        if hit is not None:
            return hit
        out = self._convert(ex)
        self._memo[ex] = out
        return out

    def _convert(self, ex: sp.Basic) -> ca.SX:
        if ex.is_Symbol:
            if ex not in self.env:
                raise KeyError(f"symbol {ex} has no value in the CasADi environment")
            return ca.SX(self.env[ex]) if isinstance(self.env[ex], (int, float)) else self.env[ex]
        if ex.is_Number or ex is sp.pi:
            return ca.SX(float(ex))
        if ex.is_Add:
            terms = [self(a) for a in ex.args]
            acc = terms[0]
            for t in terms[1:]:
                acc = acc + t
            return acc
        if ex.is_Mul:
            num, den = [], []
            for a in ex.args:
                # a**(-k): collect into the denominator so x/y is one division, not x*(1/y)
                if a.is_Pow and a.exp.is_Number and a.exp < 0:
                    den.append(self(a.base ** (-a.exp)))
                else:
                    num.append(self(a))
            acc = num[0] if num else ca.SX(1.0)
            for t in num[1:]:
                acc = acc * t
            if den:
                dacc = den[0]
                for t in den[1:]:
                    dacc = dacc * t
                acc = acc / dacc
            return acc
        if ex.is_Pow:
            base, expo = ex.args
            bx = self(base)
            if expo == sp.Rational(1, 2):
                return ca.sqrt(bx)
            if expo == -sp.Rational(1, 2):
                return 1 / ca.sqrt(bx)
            if expo.is_Integer:
                n = int(expo)
                if n < 0:
                    return 1 / self(base ** (-n))
                if n == 1:
                    return bx
                if n == 2:
                    return bx**2  # SX turns this into OP_SQ
                half = self(base ** (n // 2))
                sq = half**2
                return sq * bx if n % 2 else sq
            return ca.power(bx, self(expo))
        if isinstance(ex, sp.atan2):
            return ca.atan2(self(ex.args[0]), self(ex.args[1]))
        if isinstance(ex, sp.cot):
            return 1 / ca.tan(self(ex.args[0]))
        if isinstance(ex, sp.csc):
            return 1 / ca.sin(self(ex.args[0]))
        if isinstance(ex, sp.sec):
            return 1 / ca.cos(self(ex.args[0]))
        for fn, cfn in _UNARY.items():
            if isinstance(ex, fn):
                return cfn(self(ex.args[0]))
        raise NotImplementedError(f"no CasADi translation for {type(ex).__name__}: {ex}")


def operation_counts(f: ca.Function) -> dict[str, int]:
    """Arithmetic operations of an SX function: as expanded trees (no sharing of common
    subexpressions at all) and as the instruction list CasADi executes (after ``cse``). A call
    of another SX function (a call node, e.g. the parametric RK4 step's stages) counts that
    function's operations at each call."""
    n_ops, trees = _counts(f, [[0] * f.nnz_in(i) for i in range(f.n_in())])
    return {"ops_tree": int(sum(sum(t) for t in trees)), "ops_cse": int(n_ops)}


def _counts(f: ca.Function, in_trees: list[list[int]]) -> tuple[int, list[list[int]]]:
    """(operations executed, tree size of each output nonzero) of ``f`` whose input nonzeros
    have the tree sizes ``in_trees``."""
    skip = {ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST, ca.OP_PARAMETER}
    tree: dict[int, int] = {}  # work register -> tree size of the value it currently holds
    out_trees = [[0] * f.nnz_out(i) for i in range(f.n_out())]
    n_ops = 0
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        outs = f.instruction_output(k)
        ins = f.instruction_input(k)
        if op == ca.OP_OUTPUT:
            out_trees[outs[0]][outs[1]] = tree.get(ins[0], 0)
        elif op == ca.OP_INPUT:
            tree[outs[0]] = in_trees[ins[0]][ins[1]]
        elif op in (ca.OP_CONST, ca.OP_PARAMETER):
            tree[outs[0]] = 0
        elif op == ca.OP_CALL:
            (name,) = f.get_function()  # the one callee of the functions generated here
            g = f.get_function(name)
            flat = [tree.get(i, 0) for i in ins]
            args, at = [], 0
            for i in range(g.n_in()):
                args.append(flat[at:at + g.nnz_in(i)])
                at += g.nnz_in(i)
            g_ops, g_trees = _counts(g, args)
            n_ops += g_ops
            for reg, size in zip(outs, [t for ts in g_trees for t in ts]):
                if reg >= 0:
                    tree[reg] = size
        elif op not in skip:
            n_ops += 1
            tree[outs[0]] = 1 + sum(tree.get(i, 0) for i in ins if i >= 0)
    return n_ops, out_trees
