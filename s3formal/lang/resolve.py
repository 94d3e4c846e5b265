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
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from s3formal.errors import SpecError
from s3formal.fmt import did_you_mean
from s3formal.lang import ir
from s3formal.lang.parser import parse


@dataclass(frozen=True)
class StateVar:
    """A state variable read from the observation vector, with its per-component domain."""

    name: str
    start: int
    stop: int | None
    lo: float
    hi: float
    span: ir.Span = field(compare=False)

    @property
    def type(self) -> ir.Type:
        return ir.REAL if self.stop is None else ir.Type(self.stop - self.start)

    @property
    def size(self) -> int:
        return 1 if self.stop is None else self.stop - self.start

    @property
    def end(self) -> int:
        """One past the last observation index read."""
        return self.start + self.size


@dataclass(frozen=True)
class ObjectVar:
    """One object supplied at runtime (``real`` or ``vecK``)."""

    name: str
    type: ir.Type
    lo: float
    hi: float
    span: ir.Span = field(compare=False)


@dataclass(frozen=True)
class ObjectSet:
    """A finite set of objects; ``count is None`` means sized at runtime (``[*]``)."""

    name: str
    type: ir.Type
    count: int | None
    lo: float
    hi: float
    span: ir.Span = field(compare=False)


@dataclass(frozen=True)
class Constraint:
    """A named constraint: its resolved formula, the source formula, and what it reads."""

    name: str
    formula: ir.Formula
    source: ir.Formula
    span: ir.Span = field(compare=False)
    states: tuple[str, ...] = ()
    objects: tuple[str, ...] = ()
    sets: tuple[str, ...] = ()


@dataclass(frozen=True)
class Spec:
    """A checked spec: the conjunction of its constraints over its states and objects."""

    name: str
    filename: str
    source: str = field(repr=False, compare=False)
    module: ir.Module = field(repr=False)
    consts: tuple[tuple[str, float], ...]
    states: tuple[StateVar, ...]
    objects: tuple[ObjectVar, ...]
    sets: tuple[ObjectSet, ...]
    constraints: tuple[Constraint, ...]

    @property
    def obs_size(self) -> int:
        """The least observation length the spec can read."""
        return max((s.end for s in self.states), default=0)

    def state(self, name: str) -> StateVar:
        return next(s for s in self.states if s.name == name)

    def object_set(self, name: str) -> ObjectSet:
        return next(s for s in self.sets if s.name == name)

    def constraint(self, name: str) -> Constraint:
        for c in self.constraints:
            if c.name == name:
                return c
        raise KeyError(name)

    def source_line(self, line: int) -> str:
        lines = self.source.splitlines()
        return lines[line - 1] if 0 < line <= len(lines) else ""


# ---------------------------------------------------------------------------------------------------------


class _Resolver:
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

    def error(self, message: str, span: ir.Span) -> SpecError:
        line = self.lines[span.line - 1] if 0 < span.line <= len(self.lines) else ""
        return SpecError(message, self.filename, span.line, span.col, line)

    # -- declarations -------------------------------------------------------------------------------------
    def run(self) -> Spec:
        constraints: list[Constraint] = []
        for d in self.module.decls:
            span = d.span  # type: ignore[attr-defined]
            if d.name in self.declared:
                first = self.declared[d.name]
                raise self.error(f"'{d.name}' is already declared (line {first.line})", span)
            self.declared[d.name] = span
            if isinstance(d, ir.ConstDecl):
                self.consts[d.name] = self.const_value(d.expr, "a constant")
            elif isinstance(d, ir.StateDecl):
                self.declare_state(d)
            elif isinstance(d, ir.ObjectDecl):
                lo, hi = self.bounds(d.bounds)
                self.objects[d.name] = ObjectVar(d.name, d.type, lo, hi, span)
            elif isinstance(d, ir.ObjectSetDecl):
                lo, hi = self.bounds(d.bounds)
                self.sets[d.name] = ObjectSet(d.name, d.type, d.count, lo, hi, span)
            elif isinstance(d, ir.ConstraintDecl):
                constraints.append(self.constraint(d))
        return Spec(
            name=self.module.name or Path(self.filename).stem,
            filename=self.filename,
            source=self.text,
            module=self.module,
            consts=tuple(self.consts.items()),
            states=tuple(self.states.values()),
            objects=tuple(self.objects.values()),
            sets=tuple(self.sets.values()),
            constraints=tuple(constraints),
        )

    def declare_state(self, d: ir.StateDecl) -> None:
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
        if allow_inf and isinstance(e, ir.Inf):
            return math.inf
        if allow_inf and isinstance(e, ir.Neg) and isinstance(e.arg, ir.Inf):
            return -math.inf
        value = self.fold(e, what)
        if not math.isfinite(value):
            raise self.error(f"{what} must be a finite number, but this evaluates to {value}", e.span)  # type: ignore[attr-defined]
        return value

    def fold(self, e: ir.Expr, what: str) -> float:
        span = e.span  # type: ignore[attr-defined]
        if isinstance(e, ir.Num):
            return e.value
        if isinstance(e, ir.Name):
            if e.id in self.consts:
                return self.consts[e.id]
            if e.id in self.declared:
                raise self.error(f"{what} may use only numbers and constants, not '{e.id}'", span)
            hint = did_you_mean(e.id, self.consts)
            raise self.error(f"unknown name '{e.id}' (constants must be declared before use){hint}", span)
        if isinstance(e, ir.Inf):
            raise self.error("'inf' may only be used as a norm order or a domain bound", span)
        if isinstance(e, ir.Neg):
            return -self.fold(e.arg, what)
        if isinstance(e, ir.Pow):
            return self.checked(lambda: self.fold(e.base, what) ** e.exp, span)
        if isinstance(e, ir.BinOp):
            a, b = self.fold(e.lhs, what), self.fold(e.rhs, what)
            if e.op == "/" and b == 0:
                raise self.error("division by zero", e.rhs.span)  # type: ignore[attr-defined]
            ops: dict[str, Callable[[], float]] = {
                "+": lambda: a + b,
                "-": lambda: a - b,
                "*": lambda: a * b,
                "/": lambda: a / b,
            }
            return self.checked(ops[e.op], span)
        if isinstance(e, ir.Call) and e.func in ("abs", "min", "max", "norm"):
            if e.func in ("abs", "norm") and len(e.args) >= 1:
                return abs(self.fold(e.args[0], what))
            if e.func in ("min", "max") and len(e.args) >= 2:
                vals = [self.fold(a, what) for a in e.args]
                return min(vals) if e.func == "min" else max(vals)
        raise self.error(f"{what} must be a constant real expression", span)

    def checked(self, f: Callable[[], float], span: ir.Span) -> float:
        try:
            value = f()
        except (OverflowError, ZeroDivisionError):
            value = math.inf
        if isinstance(value, complex) or not math.isfinite(value):
            raise self.error("constant expression overflows", span)
        return value

    def is_constant(self, e: ir.Expr) -> bool:
        if isinstance(e, ir.Num):
            return True
        if isinstance(e, ir.Name):
            return e.id in self.consts
        if isinstance(e, ir.Neg):
            return self.is_constant(e.arg)
        if isinstance(e, ir.Pow):
            return self.is_constant(e.base)
        if isinstance(e, ir.BinOp):
            return self.is_constant(e.lhs) and self.is_constant(e.rhs)
        if isinstance(e, ir.Call) and e.func in ("abs", "min", "max"):
            return all(self.is_constant(a) for a in e.args)
        return False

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

    def formula(self, f: ir.Formula) -> ir.Formula:
        if isinstance(f, ir.BoolConst):
            return f
        if isinstance(f, ir.Compare):
            args = []
            for a in f.args:
                r, t = self.expr(a)
                if not t.is_real:
                    raise self.error(f"comparisons are between reals, but this is a {t}", a.span)  # type: ignore[attr-defined]
                args.append(r)
            return ir.Compare(f.ops, tuple(args), f.span)
        if isinstance(f, ir.Not):
            return ir.Not(self.formula(f.arg), f.span)
        if isinstance(f, ir.And):
            return ir.And(tuple(self.formula(a) for a in f.args), f.span)
        if isinstance(f, ir.Or):
            return ir.Or(tuple(self.formula(a) for a in f.args), f.span)
        if isinstance(f, ir.Implies):
            return ir.Implies(self.formula(f.lhs), self.formula(f.rhs), f.span)
        if isinstance(f, ir.Iff):
            return ir.Iff(self.formula(f.lhs), self.formula(f.rhs), f.span)
        if isinstance(f, ir.Quant):
            return self.quantifier(f)
        raise TypeError(f"unknown formula node {type(f).__name__}")

    def quantifier(self, f: ir.Quant) -> ir.Formula:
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

    def expr(self, e: ir.Expr) -> tuple[ir.Expr, ir.Type]:  # noqa: C901 - one dispatch over node types
        span: ir.Span = e.span  # type: ignore[attr-defined]
        if isinstance(e, ir.Num):
            return e, ir.REAL
        if isinstance(e, ir.Inf):
            raise self.error("'inf' may only be used as a norm order or a domain bound", span)
        if isinstance(e, ir.Name):
            return self.name(e)
        if isinstance(e, ir.Vector):
            items = []
            for item in e.items:
                r, t = self.expr(item)
                if not t.is_real:
                    raise self.error(f"vector components must be reals, but this is a {t}", item.span)  # type: ignore[attr-defined]
                items.append(r)
            return ir.Vector(tuple(items), span), ir.Type(len(items))
        if isinstance(e, ir.Index):
            base, t = self.expr(e.base)
            if t.is_real:
                raise self.error("only a vector can be indexed, but this is a real", span)
            if e.index >= t.dim:
                raise self.error(f"index {e.index} is out of range for a {t} (indices 0..{t.dim - 1})", span)
            return ir.Index(base, e.index, span), ir.REAL
        if isinstance(e, ir.Neg):
            arg, t = self.expr(e.arg)
            return ir.Neg(arg, span), t
        if isinstance(e, ir.Pow):
            base, t = self.expr(e.base)
            if not t.is_real:
                raise self.error(f"'^' applies to reals, but the base is a {t}", span)
            return ir.Pow(base, e.exp, span), t
        if isinstance(e, ir.BinOp):
            return self.binop(e)
        if isinstance(e, ir.Call):
            return self.call(e)
        raise TypeError(f"unknown expression node {type(e).__name__}")

    def name(self, e: ir.Name) -> tuple[ir.Expr, ir.Type]:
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

    def binop(self, e: ir.BinOp) -> tuple[ir.Expr, ir.Type]:
        lhs, lt = self.expr(e.lhs)
        if e.op == "/":
            if not self.is_constant(e.rhs):
                raise self.error("the divisor of '/' must be a constant expression", e.rhs.span)  # type: ignore[attr-defined]
            value = self.fold(e.rhs, "a divisor")
            if value == 0:
                raise self.error("division by zero", e.rhs.span)  # type: ignore[attr-defined]
            return ir.BinOp("/", lhs, ir.Num(value, False, e.rhs.span), e.span), lt  # type: ignore[attr-defined]
        rhs, rt = self.expr(e.rhs)
        if e.op in "+-":
            if lt != rt:
                raise self.error(f"'{e.op}' needs operands of the same type, but got {lt} and {rt}", e.span)
            return ir.BinOp(e.op, lhs, rhs, e.span), lt
        # '*'
        if not lt.is_real and not rt.is_real:
            raise self.error(f"cannot multiply a {lt} by a {rt}; use dot(u, v) for the inner product", e.span)
        return ir.BinOp("*", lhs, rhs, e.span), rt if lt.is_real else lt

    def call(self, e: ir.Call) -> tuple[ir.Expr, ir.Type]:
        f, n = e.func, len(e.args)
        if f == "norm":
            if n not in (1, 2):
                raise self.error(f"norm takes a vector and an optional order p, got {n} arguments", e.span)
            arg, _ = self.expr(e.args[0])
            p = 2.0
            if n == 2:
                p = self.const_value(e.args[1], "a norm order", allow_inf=True)
                if p < 1:
                    raise self.error(f"the order of a norm must be >= 1 or inf, got {p:g}", e.args[1].span)  # type: ignore[attr-defined]
            order: ir.Expr = ir.Inf(getattr(e.args[-1], "span", e.span)) if math.isinf(p) else ir.Num(p)
            return ir.Call("norm", (arg, order), e.span), ir.REAL
        resolved = [self.expr(a) for a in e.args]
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
