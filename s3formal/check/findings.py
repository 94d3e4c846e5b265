"""The questions ``s3formal check`` asks Z3 about a spec, and the findings they give.

With constraints ``C1..Cn`` and the domain ``D`` (bounds of states and objects):

* ``contradiction``: ``D and C1 and ... and Cn`` is unsat. The unsat core of the tracked constraints is shrunk
  to a minimal one by deletion; the constraints of each core found are set aside and the rest asked again,
  so that disjoint contradictions are all reported.
* ``vacuous``: ``D and not Ci`` is unsat.
* ``redundant``: ``D and (the others) and not Ci`` is unsat (asked only of a satisfiable spec, and not of a
  vacuous constraint). Constraints are visited from the last to the first and one found redundant is set
  aside, so that of two equivalent constraints only the later is reported. ``implied_by`` is minimal.
* ``layout_dependent`` (specs with objects): some layout in ``D`` has no state in ``D`` satisfying the spec:
  ``exists L. forall s. not spec(s, L)`` (:mod:`s3formal.check.layout`).
* ``unknown``: a question Z3 could not decide in its limits, or a constraint outside the encoded fragment.

All ground questions go to one incremental solver, the constraints tracked by assumption literals. A model
that settles a question the other way (the spec is satisfiable, a constraint can fail, ...) is re-checked
with the exact evaluator of :mod:`s3formal.check.witness`; a model that fails it becomes an ``unknown``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import z3

from s3formal.check import witness
from s3formal.check.encode import Domain, Encoder, Unsupported, build_domain, solver
from s3formal.check.layout import LayoutQuestion
from s3formal.lang.resolve import Constraint, Spec

BLOCKING = ("contradiction", "vacuous", "redundant")


@dataclass
class Finding:
    kind: str
    constraints: list[str]
    message: str
    implied_by: list[str] | None = None
    reason: str | None = None
    witness: dict[str, Any] | None = None
    counts: dict[str, int] | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.kind, "constraints": self.constraints, "message": self.message}
        for key in ("implied_by", "reason", "witness", "counts"):
            val = getattr(self, key)
            if val is not None:
                out[key] = val
        return out


@dataclass
class Report:
    spec: Spec
    findings: list[Finding] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def status(self) -> str:
        return "findings" if self.findings else "ok"

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "spec": self.spec.name,
            "status": self.status,
            "findings": [f.to_json() for f in self.findings],
        }
        if self.counts:
            out["counts"] = dict(self.counts)
        return out

    def exit_code(self, strict: bool = False) -> int:
        kinds = {f.kind for f in self.findings}
        if kinds & set(BLOCKING):
            return 1
        return 1 if strict and kinds else 0


@dataclass
class Answer:
    result: str  # "sat" | "unsat" | "unknown"
    core: list[int] | None = None  # the positive constraints of an unsat core, when the solver gave one
    model: z3.ModelRef | None = None
    reason: str = ""


SMALL_QUESTION = 2
"""Questions about at most this many constraints go to a fresh solver."""


def _is_linear(assertions: Sequence[z3.BoolRef]) -> bool:
    """Whether the questions are quantifier-free linear real arithmetic (then a QF_LRA solver, whose
    simplex is incremental, answers assumption queries much faster than the general solver)."""
    goal = z3.Goal()
    goal.add(*assertions)
    return bool(z3.Probe("is-qflra")(goal) == 1.0)


class Oracle:
    """One incremental solver: the domain, the norm definitions, and each constraint behind literals."""

    def __init__(
        self, domain: Domain, enc: Encoder, formulas: Sequence[z3.BoolRef], timeout_s: float
    ) -> None:
        self.domain, self.formulas, self.timeout_s = domain, list(formulas), timeout_s
        self.base = [*domain.state_bounds(), *domain.layout_bounds(), *enc.aux_defs]
        self.solver = solver(timeout_s, linear=_is_linear([*self.base, *formulas]))
        # the incremental solver gets a quarter of the time; set once (setting it per query costs a reset)
        self.solver.set("timeout", max(1, int(min(timeout_s, max(0.25, timeout_s / 4)) * 1000)))
        self.solver.add(*self.base)
        self.pos = [z3.Bool(f"+{i}") for i in range(len(formulas))]
        self.neg = [z3.Bool(f"-{i}") for i in range(len(formulas))]
        for i, f in enumerate(formulas):
            self.solver.add(z3.Implies(self.pos[i], f), z3.Implies(self.neg[i], z3.Not(f)))
        self.queries = 0

    def ask(self, pos: Sequence[int], neg: Sequence[int] = ()) -> Answer:
        """Is ``D and C_pos and not C_neg`` satisfiable? Within ``timeout_s`` in all.

        The incremental solver gets a quarter of the time; if it cannot decide (its nonlinear arithmetic is
        incomplete), a fresh non-incremental solver (Z3 picks nlsat, complete for polynomial arithmetic)
        gets the rest, without an unsat core.
        """
        self.queries += 1
        start = time.monotonic()
        if len(pos) + len(neg) <= SMALL_QUESTION:
            # a question about one or two constraints: a fresh solver holding just them is faster than the
            # incremental one, which carries every constraint; its answer has a core all the same
            return self._fresh(pos, neg, self.timeout_s, "", core=True)
        lits = [self.pos[i] for i in pos] + [self.neg[i] for i in neg]
        r = self.solver.check(*lits)
        if r == z3.unsat:
            index = {self.pos[i].get_id(): i for i in pos}
            core = [index[c.get_id()] for c in self.solver.unsat_core() if c.get_id() in index]
            return Answer("unsat", sorted(core))
        if r == z3.sat:
            return Answer("sat", model=self.solver.model())
        reason = self.solver.reason_unknown()
        left = self.timeout_s - (time.monotonic() - start)
        if left <= 0.05:
            return Answer("unknown", reason=reason)
        return self._fresh(pos, neg, left, reason)

    def _fresh(
        self, pos: Sequence[int], neg: Sequence[int], seconds: float, reason: str, core: bool = False
    ) -> Answer:
        """The question for a non-incremental solver (Z3 picks nlsat for polynomial arithmetic). Its
        unsat answer carries the whole of ``pos`` as the core (``core``: the tracked minimal one)."""
        fresh = solver(seconds)
        fresh.add(*self.base, *[z3.Not(self.formulas[i]) for i in neg])
        lits = [z3.Bool(f"q{i}") for i in pos]
        for lit, i in zip(lits, pos, strict=True):
            if core:
                fresh.add(z3.Implies(lit, self.formulas[i]))
            else:
                fresh.add(self.formulas[i])
        r = fresh.check(*lits) if core else fresh.check()
        if r == z3.unsat:
            if core:
                index = {lit.get_id(): i for lit, i in zip(lits, pos, strict=True)}
                return Answer(
                    "unsat", sorted(index[c.get_id()] for c in fresh.unsat_core() if c.get_id() in index)
                )
            return Answer("unsat", sorted(pos))
        if r == z3.sat:
            return Answer("sat", model=fresh.model())
        return Answer("unknown", reason=fresh.reason_unknown() or reason)

    def shrink(self, core: Sequence[int], neg: Sequence[int] = ()) -> tuple[list[int], bool]:
        """A minimal unsat subset of ``core`` (with ``neg``), by deletion; False: a query was unknown."""
        keep, exact = sorted(core), True
        for c in sorted(core):
            if c not in keep:
                continue
            trial = [k for k in keep if k != c]
            ans = self.ask(trial, neg)
            if ans.result == "unsat":
                keep = ans.core if ans.core is not None else trial
            elif ans.result == "unknown":
                exact = False
        return keep, exact


# ---------------------------------------------------------------------------------------------------------


def point_of(model: z3.ModelRef, domain: Domain) -> witness.Point:
    """The state and layout of a model, as exact rationals (irrational algebraic numbers as floats)."""

    def num(x: z3.ArithRef) -> witness.Number:
        v = model.eval(x, model_completion=True)
        if z3.is_rational_value(v):
            return Fraction(v.numerator_as_long(), v.denominator_as_long())
        if z3.is_algebraic_value(v):
            a = v.approx(30)
            return float(Fraction(a.numerator_as_long(), a.denominator_as_long()))
        raise ValueError(f"unexpected model value {v}")

    def vec(comps: list[z3.ArithRef], scalar: bool) -> witness.Value:
        vals = [num(x) for x in comps]
        return vals[0] if scalar else vals

    pt = witness.Point()
    for name, comps in domain.states.items():
        pt.states[name] = vec(comps, domain.scalar[name])
    for name, comps in domain.objects.items():
        pt.objects[name] = vec(comps, domain.scalar[name])
    for name, elems in domain.sets.items():
        pt.sets[name] = [vec(el, domain.scalar[name]) for el in elems]
    return pt


def _plain(v: witness.Value) -> Any:
    return [float(x) for x in v] if isinstance(v, list) else float(v)


class Checker:
    def __init__(self, spec: Spec, counts: dict[str, int] | None = None, timeout_s: float = 2.0) -> None:
        self.spec = spec
        self.timeout_s = timeout_s
        self.domain = build_domain(spec, counts)
        self.report = Report(spec, counts=dict(self.domain.counts))
        self.enc = Encoder(self.domain)
        self.names: list[str] = []
        self.formulas: list[z3.BoolRef] = []
        self.sources: list[Constraint] = []
        for c in spec.constraints:
            try:
                f = self.enc.formula(c.formula)
            except Unsupported as err:
                self.add("unknown", [c.name], f"cannot check {c.name}: {err.reason}", reason=err.reason)
                continue
            self.names.append(c.name)
            self.formulas.append(f)
            self.sources.append(c)
        self.unsupported = len(self.names) < len(spec.constraints)

    def add(self, kind: str, names: list[str], message: str, **extra: Any) -> None:
        involved = set(names) | set(extra.get("implied_by") or [])
        sets = {s for c in self.spec.constraints if c.name in involved for s in c.sets}
        if kind == "layout_dependent":
            sets = set(self.domain.counts)
        counts = {s: n for s, n in self.domain.counts.items() if s in sets}
        self.report.findings.append(Finding(kind, names, message, counts=counts or None, **extra))

    def rechecked(self, ans: Answer, pos: Sequence[int], neg: Sequence[int]) -> bool:
        """True unless the exact evaluator contradicts the model (outside the domain, or a wrong verdict)."""
        assert ans.model is not None
        pt = point_of(ans.model, self.domain)
        for st in self.spec.states:
            if not witness.in_domain(pt.states[st.name], st.lo, st.hi):
                return False
        for ob in self.spec.objects:
            if not witness.in_domain(pt.objects[ob.name], ob.lo, ob.hi):
                return False
        for os_ in self.spec.sets:
            if not all(witness.in_domain(el, os_.lo, os_.hi) for el in pt.sets[os_.name]):
                return False
        if any(witness.holds(self.sources[i].formula, pt) is False for i in pos):
            return False
        return not any(witness.holds(self.sources[i].formula, pt) is True for i in neg)

    def bad_model(self, names: list[str], what: str) -> None:
        reason = "the solver's model failed the exact re-check"
        self.add("unknown", names, f"could not decide whether {what}: {reason}", reason=reason)

    def run(self) -> Report:
        if not self.formulas:
            self._sort()
            return self.report
        self.oracle = Oracle(self.domain, self.enc, self.formulas, self.timeout_s)
        satisfiable = self.contradictions()
        vacuous = self.vacuous()
        if satisfiable is not False:
            self.redundant(vacuous)
        if satisfiable is True and not self.unsupported and self.domain.layout_vars():
            self.layout()
        self._sort()
        return self.report

    def layout(self) -> None:
        """The layout question (:mod:`s3formal.check.layout`) of the encoded constraints."""
        q = LayoutQuestion(self.spec, self.domain, self.enc, self.sources, self.formulas, self.timeout_s)
        found = q.run()
        if found is not None:
            extra = {"witness": found.witness} if found.witness is not None else {"reason": found.reason}
            self.add(found.kind, list(self.names), found.message, **extra)

    def _sort(self) -> None:
        order = {c.name: i for i, c in enumerate(self.spec.constraints)}
        kinds = {k: i for i, k in enumerate(("contradiction", "vacuous", "redundant", "layout_dependent"))}
        self.report.findings.sort(
            key=lambda f: (kinds.get(f.kind, 9), min((order[n] for n in f.constraints), default=-1))
        )

    # -- the questions ------------------------------------------------------------------------------------
    def contradictions(self) -> bool | None:
        """Report the disjoint minimal cores; True if the spec is satisfiable, False if not, None unknown."""
        active = list(range(len(self.formulas)))
        found = False
        while active:
            ans = self.oracle.ask(active)
            if ans.result == "sat":
                if not self.rechecked(ans, active, []):
                    self.bad_model([self.names[i] for i in active], "these constraints can hold together")
                    return None if not found else False
                return not found
            if ans.result == "unknown":
                what = "these constraints can hold together"
                self.add(
                    "unknown",
                    [self.names[i] for i in active],
                    f"could not decide whether {what}: {ans.reason}",
                    reason=ans.reason,
                )
                return False if found else None
            core, exact = self.oracle.shrink(ans.core if ans.core else active)
            names = [self.names[i] for i in core]
            if len(names) == 1:
                msg = f"{names[0]} cannot hold for any state and layout in the domain"
            else:
                msg = f"no state and layout in the domain satisfy {', '.join(names)} together"
            if not exact:
                msg += " (some smaller set could not be decided: this set may not be minimal)"
            self.add("contradiction", names, msg)
            found = True
            active = [i for i in active if i not in core]
        return False

    def vacuous(self) -> set[int]:
        out: set[int] = set()
        for i, name in enumerate(self.names):
            ans = self.oracle.ask([], [i])
            if ans.result == "unsat":
                out.add(i)
                self.add(
                    "vacuous",
                    [name],
                    f"{name} holds for every state and layout in the domain: it constrains nothing",
                )
            elif ans.result == "unknown":
                self.add(
                    "unknown",
                    [name],
                    f"could not decide whether {name} can fail: {ans.reason}",
                    reason=ans.reason,
                )
            elif not self.rechecked(ans, [], [i]):
                self.bad_model([name], f"{name} can fail")
        return out

    def redundant(self, vacuous: set[int]) -> None:
        kept = [i for i in range(len(self.names)) if i not in vacuous]
        for i in reversed(list(kept)):
            others = [j for j in kept if j != i]
            if not others:
                continue
            name = self.names[i]
            ans = self.oracle.ask(others, [i])
            if ans.result == "unsat":
                core, exact = self.oracle.shrink(ans.core if ans.core else others, [i])
                by = [self.names[j] for j in core]
                msg = f"{name} is implied by {', '.join(by)}"
                if not exact:
                    msg += " (a smaller set could not be decided: it may not be minimal)"
                self.add("redundant", [name], msg, implied_by=by)
                kept.remove(i)
            elif ans.result == "unknown":
                self.add(
                    "unknown",
                    [name],
                    f"could not decide whether {name} is implied by the others: {ans.reason}",
                    reason=ans.reason,
                )
            elif not self.rechecked(ans, others, [i]):
                self.bad_model([name], f"{name} is implied by the others")


def check_spec(spec: Spec, counts: dict[str, int] | None = None, timeout_s: float = 2.0) -> Report:
    """Every finding of ``spec`` (see the module docstring); ``counts`` sizes the ``[*]`` sets."""
    return Checker(spec, counts, timeout_s).run()
