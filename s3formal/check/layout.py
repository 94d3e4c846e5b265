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
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import z3

from s3formal import fmt
from s3formal.check import witness
from s3formal.check.encode import Domain, Encoder, const, solver
from s3formal.lang import ir
from s3formal.lang.nnf import nnf
from s3formal.lang.resolve import Constraint, Spec

GRID = 32  # at most this many grid points seed the candidate states ...
GRID_MAX = 81  # ... or up to this many, for the 3 points per component of a 3- or 4-dimensional state

_WHAT = "every layout in the domain leaves some state that satisfies the spec"


@dataclass(frozen=True)
class LayoutFinding:
    """The answer to the layout question when it is not "no such layout": a witness or an ``unknown``."""

    kind: str  # "layout_dependent" (with ``witness``) or "unknown" (with ``reason``)
    message: str
    witness: dict[str, Any] | None = None
    reason: str | None = None

    @staticmethod
    def found(layout: dict[str, Any]) -> LayoutFinding:
        shown = fmt.layout(layout)
        msg = f"some layout in the domain leaves no state that satisfies the spec, e.g. {shown}"
        return LayoutFinding("layout_dependent", msg, witness={"objects": layout})

    @staticmethod
    def unknown(reason: str) -> LayoutFinding:
        return LayoutFinding("unknown", f"could not decide whether {_WHAT}: {reason}", reason=reason)


_Witness = dict[str, Any] | list[z3.ArithRef] | None
"""The layout (JSON) of a witness, a state that satisfies the spec there, or None (undecided)."""


class LayoutQuestion:
    """The layout question of a spec's encoded constraints.

    ``sources`` are the constraints Z3 could encode and ``formulas`` their encodings by ``enc`` over
    ``domain``; :meth:`run` returns the finding (or None: no layout leaves the spec unsatisfiable).
    """

    def __init__(
        self,
        spec: Spec,
        domain: Domain,
        enc: Encoder,
        sources: Sequence[Constraint],
        formulas: Sequence[z3.BoolRef],
        timeout_s: float,
    ) -> None:
        self.spec, self.domain, self.enc = spec, domain, enc
        self.sources, self.formulas = list(sources), list(formulas)
        self.timeout_s = timeout_s
        self.used = [n for n in domain.states if any(n in c.states for c in self.sources)]
        self.spec_z3 = z3.And(*self.formulas)

    def run(self) -> LayoutFinding | None:
        """``exists L in D. forall s in D. not spec(s, L)``, within ``timeout_s`` in all.

        First a counterexample-guided loop over ground questions: find a layout where every candidate state
        fails the spec (none: no layout leaves the spec unsatisfiable, proved), then ask for a state that
        satisfies the spec there (none: that layout is the witness; one: a new candidate). The candidates
        start as a grid over the domain. With the time left (at least a quarter), the quantified question
        itself: ``ForAll(states and norm auxiliaries, domain -> not spec)`` with the layout free.
        """
        end = time.monotonic() + self.timeout_s
        decided, reason = self._ground_loop(end - self.timeout_s / 4)  # a quarter is kept for the quantified
        if decided:
            return reason if isinstance(reason, LayoutFinding) else None
        assert isinstance(reason, str)
        left = end - time.monotonic()
        if left > 0.05:
            decided, answer = self._quantified(left)
            if decided:
                return answer if isinstance(answer, LayoutFinding) else None
            reason = answer if isinstance(answer, str) and answer else reason
        return LayoutFinding.unknown(reason)

    def _ground_loop(self, deadline: float) -> tuple[bool, LayoutFinding | str | None]:
        """The counterexample-guided loop until ``deadline``: ``(True, finding or None)`` when it decided,
        else ``(False, the reason it did not)``."""
        d, enc = self.domain, self.enc
        svars = d.state_vars(self.used)
        # not spec, strengthened by a slack: a layout found with a positive slack fails every candidate by a
        # margin, which keeps the loop from creeping towards a limit; slack 0 is exactly "not spec".
        slack = z3.Real("_slack")
        enc.slack = slack
        try:
            bad = enc.formula(nnf(ir.Not(ir.And(tuple(c.formula for c in self.sources)))))
        finally:
            enc.slack = None
        cands = _grid(svars, self._state_ranges(self.used))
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
                    return True, None
                levels.pop(0)
                continue
            if r == z3.unknown:
                return False, s.reason_unknown()
            found = self._layout_witness(s.model(), deadline)
            if found is None:
                return False, "timeout"
            if isinstance(found, list):
                cands.append(found)
                if levels[0] == 0 and len(levels) > 1:
                    levels.pop(0)
                continue
            return True, LayoutFinding.found(found)
        return False, "timeout"

    def _quantified(self, left: float) -> tuple[bool, LayoutFinding | str | None]:
        """The quantified question within ``left`` seconds: ``(True, finding or None)`` when decided,
        else ``(False, the solver's reason, possibly empty)``."""
        d, enc = self.domain, self.enc
        bound = [*d.state_vars(self.used), *enc.aux_vars]
        inner = z3.Implies(z3.And(*d.state_bounds(self.used), *enc.aux_defs), z3.Not(self.spec_z3))
        s = solver(left)
        s.add(*d.layout_bounds(), z3.ForAll(bound, inner) if bound else inner)
        r = s.check()
        if r == z3.unsat:
            return True, None
        if r == z3.sat:
            found = self._layout_witness(s.model(), time.monotonic() + self.timeout_s)
            if isinstance(found, dict):
                return True, LayoutFinding.found(found)
            if isinstance(found, list):
                return True, LayoutFinding.unknown("the solver's model failed the exact re-check")
        return False, s.reason_unknown()

    def _state_ranges(self, used: Sequence[str]) -> list[tuple[float, float]]:
        out = []
        for n in used:
            st = self.spec.state(n)
            out += [(st.lo, st.hi)] * st.size
        return out

    def _layout_witness(self, model: z3.ModelRef, deadline: float) -> _Witness:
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
        s.add(*d.state_bounds(), *enc.aux_defs, self.spec_z3)
        s.add(*[v == x for v, x in zip(lvars, values, strict=True)])
        r = s.check()
        if r == z3.sat:
            m = s.model()
            return [
                _numeral(m.eval(v, model_completion=True), lo, hi)
                for v, (lo, hi) in zip(d.state_vars(self.used), self._state_ranges(self.used), strict=True)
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
