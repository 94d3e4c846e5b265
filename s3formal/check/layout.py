"""The layout question of ``s3formal check``: does some layout leave no state satisfying the spec?

``exists L in D. forall s in D. not spec(s, L)`` has a quantifier alternation. It is asked first as a
counterexample-guided loop of ground questions, then, with the time left, as the quantified question itself.
Any layout reported is re-checked by a ground question (no state satisfies the spec there) and lies in the
domain.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from fractions import Fraction
from typing import TYPE_CHECKING, Any

import z3

from s3formal import fmt
from s3formal.check import witness
from s3formal.check.encode import const, solver
from s3formal.lang import ir
from s3formal.lang.nnf import nnf

if TYPE_CHECKING:
    from s3formal.check.findings import Checker

GRID = 32  # at most this many grid points seed the candidate states ...
GRID_MAX = 81  # ... or up to this many, for the 3 points per component of a 3- or 4-dimensional state


class LayoutQuestion:
    """Asks the layout question of a checker's spec and adds its finding (if any) to the checker."""

    def __init__(self, ch: Checker) -> None:
        self.ch = ch
        self.spec, self.domain, self.enc = ch.spec, ch.domain, ch.enc
        self.sources, self.formulas, self.names = ch.sources, ch.formulas, ch.names
        self.timeout_s = ch.timeout_s

    def run(self) -> None:
        """``exists L in D. forall s in D. not spec(s, L)``, within ``timeout_s`` in all.

        First a counterexample-guided loop over ground questions: find a layout where every candidate state
        fails the spec (none: no layout leaves the spec unsatisfiable, proved), then ask for a state that
        satisfies the spec there (none: that layout is the witness; one: a new candidate). The candidates
        start as a grid over the domain. With the time left (at least a quarter), the quantified question
        itself: ``ForAll(states and norm auxiliaries, domain -> not spec)`` with the layout free.
        """
        d, enc = self.domain, self.enc
        end = time.monotonic() + self.timeout_s
        deadline = end - self.timeout_s / 4  # a quarter is kept for the quantified question
        used = [n for n in d.states if any(n in c.states for c in self.sources)]
        svars = d.state_vars(used)
        spec = z3.And(*self.formulas)
        # not spec, strengthened by a slack: a layout found with a positive slack fails every candidate by a
        # margin, which keeps the loop from creeping towards a limit; slack 0 is exactly "not spec".
        slack = z3.Real("_slack")
        enc.slack = slack
        try:
            bad = enc.formula(nnf(ir.Not(ir.And(tuple(c.formula for c in self.sources)))))
        finally:
            enc.slack = None
        names = list(self.names)
        what = "every layout in the domain leaves some state that satisfies the spec"
        reason = "timeout"
        cands = _grid(svars, self._state_ranges(used))
        levels = [Fraction(0), Fraction(1, 10), Fraction(1, 100), Fraction(0)]
        while levels and time.monotonic() < deadline - 0.05:
            s = solver(deadline - time.monotonic())
            s.add(*d.layout_bounds())
            for k, cand in enumerate(cands):
                sub = [(slack, const(levels[0])), *zip(svars, cand, strict=True)]
                sub += [(t, z3.Real(f"{t}@{k}")) for t in enc.aux_vars]
                s.add(*[z3.substitute(a, *sub) for a in enc.aux_defs], z3.substitute(bad, *sub))
            r = s.check()
            if r == z3.unsat:
                if levels[0] == 0:
                    return
                levels.pop(0)
                continue
            if r == z3.unknown:
                reason = s.reason_unknown()
                break
            found = self._layout_witness(s.model(), spec, deadline)
            if found is None:
                reason = "timeout"
                break
            if isinstance(found, list):
                cands.append(found)
                if levels[0] == 0 and len(levels) > 1:
                    levels.pop(0)
                continue
            layout = found
            shown = fmt.layout(layout)
            msg = f"some layout in the domain leaves no state that satisfies the spec, e.g. {shown}"
            self.ch.add("layout_dependent", names, msg, witness={"objects": layout})
            return
        left = end - time.monotonic()
        if left > 0.05:
            bound = [*svars, *enc.aux_vars]
            inner = z3.Implies(z3.And(*d.state_bounds(used), *enc.aux_defs), z3.Not(spec))
            s = solver(left)
            s.add(*d.layout_bounds(), z3.ForAll(bound, inner) if bound else inner)
            r = s.check()
            if r == z3.unsat:
                return
            if r == z3.sat:
                found = self._layout_witness(s.model(), spec, time.monotonic() + self.timeout_s)
                if isinstance(found, dict):
                    shown = fmt.layout(found)
                    msg = f"some layout in the domain leaves no state that satisfies the spec, e.g. {shown}"
                    self.ch.add("layout_dependent", names, msg, witness={"objects": found})
                    return
                if isinstance(found, list):
                    self.ch.bad_model(names, what)
                    return
            reason = s.reason_unknown() or reason
        self.ch.add("unknown", names, f"could not decide whether {what}: {reason}", reason=reason)

    def _state_ranges(self, used: Sequence[str]) -> list[tuple[float, float]]:
        out = []
        for n in used:
            st = self.spec.state(n)
            out += [(st.lo, st.hi)] * st.size
        return out

    def _layout_witness(
        self, model: z3.ModelRef, spec: z3.BoolRef, deadline: float
    ) -> dict[str, Any] | list[z3.ArithRef] | None:
        """For the layout of ``model``: the layout (JSON) when no state satisfies the spec there, else a
        state that does (a new candidate), or None when that could not be decided."""
        d, enc = self.domain, self.enc
        lvars = d.layout_vars()
        ranges = self._layout_ranges()
        values = [
            _numeral(model.eval(v, model_completion=True), lo, hi)
            for v, (lo, hi) in zip(lvars, ranges, strict=True)
        ]
        s = solver(max(0.05, deadline - time.monotonic()))
        s.add(*d.state_bounds(), *enc.aux_defs, spec)
        s.add(*[v == x for v, x in zip(lvars, values, strict=True)])
        r = s.check()
        if r == z3.sat:
            m = s.model()
            used = [n for n in d.states if any(n in c.states for c in self.sources)]
            return [
                _numeral(m.eval(v, model_completion=True), lo, hi)
                for v, (lo, hi) in zip(d.state_vars(used), self._state_ranges(used), strict=True)
            ]
        if r == z3.unknown:
            return None
        exact = [_fraction(x) for x in values]
        if not all(witness.in_domain(q, lo, hi) for q, (lo, hi) in zip(exact, ranges, strict=True)):
            return None
        it = iter(exact)
        layout: dict[str, Any] = {}
        for name, comps in d.objects.items():
            vals = [float(next(it)) for _ in comps]
            layout[name] = vals[0] if d.scalar[name] else vals
        for name, elems in d.sets.items():
            els = []
            for el in elems:
                vals = [float(next(it)) for _ in el]
                els.append(vals[0] if d.scalar[name] else vals)
            layout[name] = els
        return layout

    def _layout_ranges(self) -> list[tuple[float, float]]:
        """The bounds of each layout variable, in the order of :meth:`Domain.layout_vars`."""
        out: list[tuple[float, float]] = []
        for o in self.spec.objects:
            out += [(o.lo, o.hi)] * len(self.domain.objects[o.name])
        for st in self.spec.sets:
            out += [(st.lo, st.hi)] * sum(len(el) for el in self.domain.sets[st.name])
        return out


def _fraction(v: z3.ArithRef) -> Fraction:
    return Fraction(v.numerator_as_long(), v.denominator_as_long())


def _numeral(v: z3.ArithRef, lo: float = -math.inf, hi: float = math.inf) -> z3.ArithRef:
    """A rational numeral for a model value (irrational ones rounded, then clipped into ``[lo, hi]``)."""
    if z3.is_algebraic_value(v):
        v = v.approx(30)
        q = Fraction(v.numerator_as_long(), v.denominator_as_long())
        if math.isfinite(lo):
            q = max(q, Fraction(repr(lo)))
        if math.isfinite(hi):
            q = min(q, Fraction(repr(hi)))
        return const(q)
    return v


def _grid(svars: Sequence[z3.ArithRef], ranges: Sequence[tuple[float, float]]) -> list[list[z3.ArithRef]]:
    """Candidate states: a grid of ``m`` points per component (``m`` odd, ``m ** dims <= GRID``)."""
    dims = len(svars)
    if dims == 0:
        return [[]]
    m = 1
    while (m + 2) ** dims <= GRID:
        m += 2
    if m == 1 and 3**dims <= GRID_MAX:
        m = 3
    axes = []
    for lo, hi in ranges:
        # a one-sided or unbounded component is sampled over a finite stretch of its domain
        a = (
            Fraction(repr(lo))
            if math.isfinite(lo)
            else (Fraction(repr(hi)) - 200 if math.isfinite(hi) else -100)
        )
        b = Fraction(repr(hi)) if math.isfinite(hi) else a + 200
        axes.append([a + (b - a) * Fraction(2 * i + 1, 2 * m) if m > 1 else (a + b) / 2 for i in range(m)])
    return [[const(x) for x in pt] for pt in itertools.product(*axes)]
