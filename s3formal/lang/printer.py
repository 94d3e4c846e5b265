"""Print the IR back as spec text, with the fewest parentheses that keep the structure.

``parse(print_module(m)) == m`` for every module ``m`` the parser builds (spans aside): n-ary ``and``/``or``
nodes print as one chain, a nested one gets parentheses, and so do ``->``'s left side, ``<->``'s sides and
quantifiers inside other operators (a quantifier's body extends as far right as possible).
"""

from __future__ import annotations

from s3formal.lang import ir
from s3formal.lang.walk import Walker

# formula levels, loosest first
_F_QUANT, _F_IFF, _F_IMP, _F_OR, _F_AND, _F_NOT, _F_ATOM = range(7)
# expression levels, loosest first
_E_SUM, _E_PROD, _E_UNARY, _E_POW, _E_POSTFIX, _E_PRIMARY = range(6)


class _Printer(Walker[str]):
    """``walk(node, level)``: spec text for an expression or formula, parenthesised if it binds looser
    than ``level``."""

    def walk_Num(self, e: ir.Num, level: int) -> str:
        if e.value < 0:
            return _wrap(f"-{ir.format_number(-e.value, e.integer)}", _E_UNARY, level)
        return ir.format_number(e.value, e.integer)

    def walk_Inf(self, e: ir.Inf, level: int) -> str:
        return "inf"

    def walk_Name(self, e: ir.Name, level: int) -> str:
        return e.id

    def walk_StateRef(self, e: ir.StateRef | ir.ObjectRef | ir.VarRef, level: int) -> str:
        return e.name

    walk_ObjectRef = walk_VarRef = walk_StateRef

    def walk_ElemRef(self, e: ir.ElemRef, level: int) -> str:
        return f"{e.set_name}<{e.index}>"  # only in expanded formulas: shown as SET<j>, which does not parse

    def walk_Vector(self, e: ir.Vector, level: int) -> str:
        return "[" + ", ".join(self.walk(x, _E_SUM) for x in e.items) + "]"

    def walk_Index(self, e: ir.Index, level: int) -> str:
        return f"{self.walk(e.base, _E_POSTFIX)}[{e.index}]"

    def walk_Neg(self, e: ir.Neg, level: int) -> str:
        return _wrap("-" + self.walk(e.arg, _E_UNARY), _E_UNARY, level)

    def walk_Pow(self, e: ir.Pow, level: int) -> str:
        return _wrap(f"{self.walk(e.base, _E_POSTFIX)}^{e.exp}", _E_POW, level)

    def walk_BinOp(self, e: ir.BinOp, level: int) -> str:
        mine = _E_SUM if e.op in "+-" else _E_PROD
        return _wrap(f"{self.walk(e.lhs, mine)} {e.op} {self.walk(e.rhs, mine + 1)}", mine, level)

    def walk_Call(self, e: ir.Call, level: int) -> str:
        return f"{e.func}(" + ", ".join(self.walk(a, _E_SUM) for a in e.args) + ")"

    def walk_BoolConst(self, f: ir.BoolConst, level: int) -> str:
        return "true" if f.value else "false"

    def walk_Compare(self, f: ir.Compare, level: int) -> str:
        parts = [self.walk(f.args[0], _E_SUM)]
        for op, arg in zip(f.ops, f.args[1:], strict=True):
            parts += [op, self.walk(arg, _E_SUM)]
        return " ".join(parts)

    def walk_Not(self, f: ir.Not, level: int) -> str:
        return _wrap("not " + self.walk(f.arg, _F_NOT), _F_NOT, level)

    def walk_And(self, f: ir.And, level: int) -> str:
        return _wrap(" and ".join(self.walk(a, _F_NOT) for a in f.args), _F_AND, level)

    def walk_Or(self, f: ir.Or, level: int) -> str:
        return _wrap(" or ".join(self.walk(a, _F_AND) for a in f.args), _F_OR, level)

    def walk_Implies(self, f: ir.Implies, level: int) -> str:
        return _wrap(f"{self.walk(f.lhs, _F_OR)} -> {self.walk(f.rhs, _F_IMP)}", _F_IMP, level)

    def walk_Iff(self, f: ir.Iff, level: int) -> str:
        return _wrap(f"{self.walk(f.lhs, _F_IMP)} <-> {self.walk(f.rhs, _F_IMP)}", _F_IFF, level)

    def walk_Quant(self, f: ir.Quant, level: int) -> str:
        q = "forall" if f.universal else "exists"
        return _wrap(f"{q} {f.var} in {f.set_name}: {self.walk(f.body, _F_QUANT)}", _F_QUANT, level)

    def walk_ConstDecl(self, d: ir.ConstDecl, level: int) -> str:
        return f"const {d.name} = {self.walk(d.expr, _E_SUM)}"

    def walk_StateDecl(self, d: ir.StateDecl, level: int) -> str:
        sl = f"{d.start}" if d.stop is None else f"{d.start}:{d.stop}"
        return f"state {d.name} = obs[{sl}]{_bounds(d.bounds)}"

    def walk_ObjectDecl(self, d: ir.ObjectDecl, level: int) -> str:
        return f"object {d.name} : {d.type}{_bounds(d.bounds)}"

    def walk_ObjectSetDecl(self, d: ir.ObjectSetDecl, level: int) -> str:
        n = "*" if d.count is None else str(d.count)
        return f"objects {d.name} : {d.type}[{n}]{_bounds(d.bounds)}"

    def walk_ConstraintDecl(self, d: ir.ConstraintDecl, level: int) -> str:
        return f"constraint {d.name} : {self.walk(d.formula, _F_QUANT)}"


_PRINTER = _Printer()


def print_expr(e: ir.Expr, level: int = _E_SUM) -> str:
    """Spec text for an expression, parenthesised if it binds looser than ``level``."""
    return _PRINTER.walk(e, level)


def print_formula(f: ir.Formula, level: int = _F_QUANT) -> str:
    """Spec text for a formula, parenthesised if it binds looser than ``level``."""
    return _PRINTER.walk(f, level)


def _wrap(text: str, mine: int, context: int) -> str:
    return f"({text})" if mine < context else text


def _bounds(b: ir.Bounds | None) -> str:
    return "" if b is None else f" in [{print_expr(b.lo)}, {print_expr(b.hi)}]"


def print_decl(d: ir.Decl) -> str:
    return _PRINTER.walk(d, 0)


def print_module(m: ir.Module) -> str:
    """The whole spec as text, one declaration per line."""
    lines = [f"spec {m.name}"] if m.name is not None else []
    lines += [print_decl(d) for d in m.decls]
    return "\n".join(lines) + "\n"
