"""Name resolution and type checking: from a parsed :class:`~s3formal.lang.ir.Module` to a :class:`Spec`.

The pass checks every rule of the contract that the grammar cannot (unique names, slices that do not
overlap, bounds LO <= HI, types of every operator, constant divisors and norm orders, quantified variables
that shadow nothing) and rewrites each constraint's formula so that every :class:`~s3formal.lang.ir.Name`
becomes a :class:`~s3formal.lang.ir.StateRef`, :class:`~s3formal.lang.ir.ObjectRef`,
:class:`~s3formal.lang.ir.VarRef` or, for a constant, a :class:`~s3formal.lang.ir.Num`. Constant
subexpressions of ``/``, ``norm``'s order and bounds are folded to numbers.
"""

from __future__ import annotations

import math
from pathlib import Path

from s3formal.errors import SpecError
from s3formal.fmt import did_you_mean
from s3formal.lang import ir
from s3formal.lang.consts import ConstFolder
from s3formal.lang.parser import parse
from s3formal.lang.spec import Constraint, ObjectSet, ObjectVar, Spec, StateVar
from s3formal.lang.walk import FormulaRebuild

__all__ = [
    "Constraint",
    "ObjectSet",
    "ObjectVar",
    "Spec",
    "StateVar",
    "check_module",
    "load_spec",
    "parse_spec",
]


class _Resolver(FormulaRebuild):
    """One walker over declarations, formulas (rebuilt resolved) and expressions (to a resolved expression
    and its type: :meth:`typed`)."""

    def __init__(self, module: ir.Module, filename: str, text: str) -> None:
        self.module = module
        self.filename = filename
        self.text = text
        self.lines = text.splitlines()
        self.consts: dict[str, float] = {}
        self.states: dict[str, StateVar] = {}
        self.objects: dict[str, ObjectVar] = {}
        self.sets: dict[str, ObjectSet] = {}
        self.declared: dict[str, ir.Span] = {}
        # per-constraint bookkeeping
        self.bound: dict[str, ir.VarRef] = {}
        self.reads: dict[str, set[str]] = {}
        self.constraints: list[Constraint] = []
        self.folder = ConstFolder(self.consts, self.declared, self.error)

    def error(self, message: str, span: ir.Span) -> SpecError:
        line = self.lines[span.line - 1] if 0 < span.line <= len(self.lines) else ""
        return SpecError(message, self.filename, span.line, span.col, line)

    # -- declarations -------------------------------------------------------------------------------------
    def run(self) -> Spec:
        for d in self.module.decls:
            span = d.span  # type: ignore[attr-defined]
            if d.name in self.declared:
                first = self.declared[d.name]
                raise self.error(f"'{d.name}' is already declared (line {first.line})", span)
            self.declared[d.name] = span
            self.walk(d)
        return Spec(
            name=self.module.name or Path(self.filename).stem,
            filename=self.filename,
            source=self.text,
            module=self.module,
            consts=tuple(self.consts.items()),
            states=tuple(self.states.values()),
            objects=tuple(self.objects.values()),
            sets=tuple(self.sets.values()),
            constraints=tuple(self.constraints),
        )

    def walk_ConstDecl(self, d: ir.ConstDecl) -> None:
        self.consts[d.name] = self.const_value(d.expr, "a constant")

    def walk_ObjectDecl(self, d: ir.ObjectDecl) -> None:
        lo, hi = self.bounds(d.bounds)
        self.objects[d.name] = ObjectVar(d.name, d.type, lo, hi, d.span)

    def walk_ObjectSetDecl(self, d: ir.ObjectSetDecl) -> None:
        lo, hi = self.bounds(d.bounds)
        self.sets[d.name] = ObjectSet(d.name, d.type, d.count, lo, hi, d.span)

    def walk_ConstraintDecl(self, d: ir.ConstraintDecl) -> None:
        self.constraints.append(self.constraint(d))

    def walk_StateDecl(self, d: ir.StateDecl) -> None:
        lo, hi = self.bounds(d.bounds)
        var = StateVar(d.name, d.start, d.stop, lo, hi, d.span)
        for other in self.states.values():
            if var.start < other.end and other.start < var.end:
                where = f"that of '{other.name}' (line {other.span.line})"
                raise self.error(f"observation slice of '{d.name}' overlaps {where}", d.span)
        self.states[d.name] = var

    def bounds(self, b: ir.Bounds | None) -> tuple[float, float]:
        if b is None:
            return -math.inf, math.inf
        lo = self.const_value(b.lo, "a bound", allow_inf=True)
        hi = self.const_value(b.hi, "a bound", allow_inf=True)
        if lo == math.inf or hi == -math.inf:
            raise self.error("a domain [LO, HI] needs LO < inf and HI > -inf", b.span)
        if lo > hi:
            raise self.error(f"empty domain: lower bound {lo:g} is greater than upper bound {hi:g}", b.span)
        return lo, hi

    # -- constant expressions -----------------------------------------------------------------------------
    def const_value(self, e: ir.Expr, what: str, allow_inf: bool = False) -> float:
        """The value of a constant expression (numbers and earlier constants only)."""
        return self.folder.value(e, what, allow_inf)

    # -- constraints --------------------------------------------------------------------------------------
    def constraint(self, d: ir.ConstraintDecl) -> Constraint:
        self.bound = {}
        self.reads = {"states": set(), "objects": set(), "sets": set()}
        formula = self.formula(d.formula)

        def ordered(names: set[str], table: dict[str, object]) -> tuple[str, ...]:
            return tuple(n for n in table if n in names)

        return Constraint(
            d.name,
            formula,
            d.formula,
            d.span,
            ordered(self.reads["states"], self.states),  # type: ignore[arg-type]
            ordered(self.reads["objects"], self.objects),  # type: ignore[arg-type]
            ordered(self.reads["sets"], self.sets),  # type: ignore[arg-type]
        )

    def walk_Compare(self, f: ir.Compare) -> ir.Formula:
        args = []
        for a in f.args:
            r, t = self.typed(a)
            if not t.is_real:
                raise self.error(f"comparisons are between reals, but this is a {t}", a.span)  # type: ignore[attr-defined]
            args.append(r)
        return ir.Compare(f.ops, tuple(args), f.span)

    def walk_Quant(self, f: ir.Quant) -> ir.Formula:
        var_span = f.var_span if f.var_span.line else f.span
        set_span = f.set_span if f.set_span.line else f.span
        if f.var in self.declared:
            raise self.error(f"quantified variable '{f.var}' shadows the declared name '{f.var}'", var_span)
        if f.var in self.bound:
            raise self.error(
                f"quantified variable '{f.var}' shadows an enclosing quantified variable", var_span
            )
        if f.set_name not in self.sets:
            what = "is not declared" if f.set_name not in self.declared else "is not a set of objects"
            raise self.error(f"'{f.set_name}' {what}: a quantifier ranges over an 'objects' set", set_span)
        oset = self.sets[f.set_name]
        self.reads["sets"].add(oset.name)
        self.bound[f.var] = ir.VarRef(f.var, oset.name, oset.type.dim, f.span)
        try:
            body = self.formula(f.body)
        finally:
            del self.bound[f.var]
        return ir.Quant(f.universal, f.var, f.set_name, body, f.span, f.var_span, f.set_span)

    def typed(self, e: ir.Expr) -> tuple[ir.Expr, ir.Type]:
        return self.walk(e)  # type: ignore[no-any-return]

    def walk_Num(self, e: ir.Num) -> tuple[ir.Expr, ir.Type]:
        return e, ir.REAL

    def walk_Inf(self, e: ir.Inf) -> tuple[ir.Expr, ir.Type]:
        raise self.error("'inf' may only be used as a norm order or a domain bound", e.span)

    def walk_Vector(self, e: ir.Vector) -> tuple[ir.Expr, ir.Type]:
        items = []
        for item in e.items:
            r, t = self.typed(item)
            if not t.is_real:
                raise self.error(f"vector components must be reals, but this is a {t}", item.span)  # type: ignore[attr-defined]
            items.append(r)
        return ir.Vector(tuple(items), e.span), ir.Type(len(items))

    def walk_Index(self, e: ir.Index) -> tuple[ir.Expr, ir.Type]:
        base, t = self.typed(e.base)
        if t.is_real:
            raise self.error("only a vector can be indexed, but this is a real", e.span)
        if e.index >= t.dim:
            raise self.error(f"index {e.index} is out of range for a {t} (indices 0..{t.dim - 1})", e.span)
        return ir.Index(base, e.index, e.span), ir.REAL

    def walk_Neg(self, e: ir.Neg) -> tuple[ir.Expr, ir.Type]:
        arg, t = self.typed(e.arg)
        return ir.Neg(arg, e.span), t

    def walk_Pow(self, e: ir.Pow) -> tuple[ir.Expr, ir.Type]:
        base, t = self.typed(e.base)
        if not t.is_real:
            raise self.error(f"'^' applies to reals, but the base is a {t}", e.span)
        return ir.Pow(base, e.exp, e.span), t

    def walk_Name(self, e: ir.Name) -> tuple[ir.Expr, ir.Type]:
        if e.id in self.bound:
            ref = self.bound[e.id]
            return ir.VarRef(ref.name, ref.set_name, ref.dim, e.span), ir.Type(ref.dim)
        if e.id in self.consts:
            return ir.Num(self.consts[e.id], False, e.span), ir.REAL
        if e.id in self.states:
            s = self.states[e.id]
            self.reads["states"].add(s.name)
            return ir.StateRef(s.name, s.start, s.stop, e.span), s.type
        if e.id in self.objects:
            o = self.objects[e.id]
            self.reads["objects"].add(o.name)
            return ir.ObjectRef(o.name, o.type.dim, e.span), o.type
        if e.id in self.sets:
            raise self.error(
                f"'{e.id}' is a set of objects; use it through a quantifier (forall x in {e.id}: ...)", e.span
            )
        if e.id in self.declared:
            raise self.error(f"'{e.id}' is a constraint, not a value", e.span)
        known = [*self.bound, *self.consts, *self.states, *self.objects, *self.sets]
        raise self.error(f"unknown name '{e.id}'{did_you_mean(e.id, known)}", e.span)

    def walk_BinOp(self, e: ir.BinOp) -> tuple[ir.Expr, ir.Type]:
        lhs, lt = self.typed(e.lhs)
        if e.op == "/":
            if not self.folder.is_constant(e.rhs):
                raise self.error("the divisor of '/' must be a constant expression", e.rhs.span)  # type: ignore[attr-defined]
            value = self.folder.walk(e.rhs, "a divisor")
            if value == 0:
                raise self.error("division by zero", e.rhs.span)  # type: ignore[attr-defined]
            return ir.BinOp("/", lhs, ir.Num(value, False, e.rhs.span), e.span), lt  # type: ignore[attr-defined]
        rhs, rt = self.typed(e.rhs)
        if e.op in "+-":
            if lt != rt:
                raise self.error(f"'{e.op}' needs operands of the same type, but got {lt} and {rt}", e.span)
            return ir.BinOp(e.op, lhs, rhs, e.span), lt
        # '*'
        if not lt.is_real and not rt.is_real:
            raise self.error(f"cannot multiply a {lt} by a {rt}; use dot(u, v) for the inner product", e.span)
        return ir.BinOp("*", lhs, rhs, e.span), rt if lt.is_real else lt

    def walk_Call(self, e: ir.Call) -> tuple[ir.Expr, ir.Type]:
        f, n = e.func, len(e.args)
        if f == "norm":
            if n not in (1, 2):
                raise self.error(f"norm takes a vector and an optional order p, got {n} arguments", e.span)
            arg, _ = self.typed(e.args[0])
            p = 2.0
            if n == 2:
                p = self.const_value(e.args[1], "a norm order", allow_inf=True)
                if p < 1:
                    raise self.error(f"the order of a norm must be >= 1 or inf, got {p:g}", e.args[1].span)  # type: ignore[attr-defined]
            order: ir.Expr = ir.Inf(getattr(e.args[-1], "span", e.span)) if math.isinf(p) else ir.Num(p)
            return ir.Call("norm", (arg, order), e.span), ir.REAL
        resolved = [self.typed(a) for a in e.args]
        if f == "abs":
            if n != 1:
                raise self.error(f"abs takes one argument, got {n}", e.span)
        elif f in ("min", "max"):
            if n < 2:
                raise self.error(f"{f} takes at least two arguments, got {n}", e.span)
        elif f == "dot":
            if n != 2:
                raise self.error(f"dot takes two vectors, got {n} arguments", e.span)
            (_, t1), (_, t2) = resolved
            if t1.is_real or t1 != t2:
                raise self.error(f"dot takes two vectors of the same size, got {t1} and {t2}", e.span)
            return ir.Call(f, tuple(r for r, _ in resolved), e.span), ir.REAL
        for a, (_, t) in zip(e.args, resolved, strict=True):
            if not t.is_real:
                raise self.error(f"{f} takes reals, but this is a {t}", a.span)  # type: ignore[attr-defined]
        return ir.Call(f, tuple(r for r, _ in resolved), e.span), ir.REAL


def check_module(module: ir.Module, filename: str = "<spec>", text: str = "") -> Spec:
    """Resolve names and check types of a parsed module."""
    return _Resolver(module, filename, text).run()


def parse_spec(text: str, filename: str = "<spec>") -> Spec:
    """Parse and check spec text; raises :class:`~s3formal.errors.SpecError` on any error."""
    return check_module(parse(text, filename), filename, text)


def load_spec(path: str | Path) -> Spec:
    """Read, parse and check a ``.s3`` file."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise SpecError(f"cannot read spec: {err.strerror or err}", str(path), 1, 1) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        line = data[: err.start].count(b"\n") + 1
        col = err.start - (data.rfind(b"\n", 0, err.start) + 1) + 1
        raise SpecError("the spec is not valid UTF-8 text", str(path), line, col) from None
    return parse_spec(text, str(path))
