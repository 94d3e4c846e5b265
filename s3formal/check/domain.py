"""The Z3 variables of a spec inside its declared domain, and the exact numerals of its numbers.

Every state and object component is a Z3 ``Real`` with the bounds of its declaration; a set of ``N``
objects is ``N`` such elements (a ``[*]`` set is checked with a count chosen by the caller). Numbers become
the rationals of their shortest decimal form (``0.35`` is ``7/20``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import TypeAlias, Union

import z3

from s3formal.errors import ConfigError, SolverError
from s3formal.lang.resolve import Spec

Scalar: TypeAlias = z3.ArithRef
Value: TypeAlias = Union[Scalar, list[Scalar]]  # noqa: UP007 - a runtime alias
DEFAULT_COUNT = 2


class Unsupported(SolverError):
    """A formula is outside the fragment the checker decides; ``reason`` says why."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)


def rational(value: float) -> Fraction:
    """The rational a spec's number stands for: its shortest decimal form (``0.35`` is 7/20)."""
    if not math.isfinite(value):
        raise Unsupported(f"the number {value} is not finite")
    return Fraction(repr(float(value)))


def const(value: Fraction | float | int) -> Scalar:
    q = value if isinstance(value, Fraction) else rational(float(value))
    return z3.RealVal(f"{q.numerator}/{q.denominator}")


def power(e: Scalar, n: int) -> Scalar:
    """``e ** n`` as a product (a monomial for the nonlinear solver), by repeated squaring."""
    if n == 0:
        return const(1)
    if z3.is_rational_value(e):
        return const(Fraction(e.numerator_as_long(), e.denominator_as_long()) ** n)
    if n == 1:
        return e
    half = power(e, n // 2)
    sq = half * half
    return sq * e if n % 2 else sq


def zabs(e: Scalar) -> Scalar:
    return z3.If(e >= 0, e, -e)


@dataclass
class Domain:
    """The Z3 variables of a spec and their bounds.

    ``states``/``objects`` map a name to its components (a scalar has one); ``sets`` maps a set name to
    its elements, each a list of components. ``counts`` is the number of elements of each ``[*]`` set.
    """

    states: dict[str, list[Scalar]] = field(default_factory=dict)
    objects: dict[str, list[Scalar]] = field(default_factory=dict)
    sets: dict[str, list[list[Scalar]]] = field(default_factory=dict)
    bounds: dict[str, list[z3.BoolRef]] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    scalar: dict[str, bool] = field(default_factory=dict)  # a real (not a vector) state, object or element

    def state_bounds(self, names: Sequence[str] | None = None) -> list[z3.BoolRef]:
        return [b for n in (self.states if names is None else names) for b in self.bounds[n]]

    def layout_bounds(self) -> list[z3.BoolRef]:
        return [b for n in [*self.objects, *self.sets] for b in self.bounds[n]]

    def state_vars(self, names: Sequence[str] | None = None) -> list[Scalar]:
        return [v for n in (self.states if names is None else names) for v in self.states[n]]

    def layout_vars(self) -> list[Scalar]:
        out = [v for comps in self.objects.values() for v in comps]
        out += [v for elems in self.sets.values() for el in elems for v in el]
        return out


def _bounds(xs: Sequence[Scalar], lo: float, hi: float) -> list[z3.BoolRef]:
    out: list[z3.BoolRef] = []
    for x in xs:
        if math.isfinite(lo):
            out.append(x >= const(lo))
        if math.isfinite(hi):
            out.append(x <= const(hi))
    return out


def build_domain(spec: Spec, counts: dict[str, int] | None = None) -> Domain:
    """Variables for every state, object and set element of ``spec``, with their domain bounds.

    ``counts`` sizes the ``[*]`` sets (default :data:`DEFAULT_COUNT`); naming a fixed-size set or an
    unknown name there is a :class:`~s3formal.errors.ConfigError`.
    """
    counts = dict(counts or {})
    known = {s.name: s for s in spec.sets}
    for name, n in counts.items():
        if name not in known:
            raise ConfigError(f"--count {name}={n}: the spec has no set of objects named '{name}'")
        if known[name].count is not None:
            raise ConfigError(f"--count {name}={n}: '{name}' has a fixed size ({known[name].count})")
        if n < 0:
            raise ConfigError(f"--count {name}={n}: a count must be >= 0")
    d = Domain()
    for s in spec.states:
        comps = [z3.Real(s.name)] if s.stop is None else [z3.Real(f"{s.name}[{i}]") for i in range(s.size)]
        d.states[s.name] = comps
        d.scalar[s.name] = s.stop is None
        d.bounds[s.name] = _bounds(comps, s.lo, s.hi)
    for o in spec.objects:
        k = o.type.dim
        comps = [z3.Real(o.name)] if k == 0 else [z3.Real(f"{o.name}[{i}]") for i in range(k)]
        d.objects[o.name] = comps
        d.scalar[o.name] = k == 0
        d.bounds[o.name] = _bounds(comps, o.lo, o.hi)
    for st in spec.sets:
        n = st.count if st.count is not None else counts.get(st.name, DEFAULT_COUNT)
        if st.count is None:
            d.counts[st.name] = n
        k = st.type.dim
        elems: list[list[Scalar]] = []
        d.bounds[st.name] = []
        for j in range(n):
            el = [z3.Real(f"{st.name}#{j}")] if k == 0 else [z3.Real(f"{st.name}#{j}[{i}]") for i in range(k)]
            elems.append(el)
            d.bounds[st.name] += _bounds(el, st.lo, st.hi)
        d.sets[st.name] = elems
        d.scalar[st.name] = k == 0
    return d


def solver(timeout_s: float, linear: bool = False) -> z3.Solver:
    """A fresh solver with Z3's ``timeout`` (ms) and a deterministic ``rlimit`` backstop set
    (``linear``: one specialised for quantifier-free linear real arithmetic)."""
    s = z3.SolverFor("QF_LRA") if linear else z3.Solver()
    s.set("timeout", max(1, int(timeout_s * 1000)))
    s.set("rlimit", max(1, int(timeout_s * 50_000_000)))
    return s
