"""The public evaluation API: a spec compiled once, evaluated on batches of states and layouts."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import torch

from s3formal.eval.compiler import Fn, FormulaCompiler, smooth_source
from s3formal.eval.inputs import Batch, make_batch
from s3formal.eval.reads import unpropagated_reads
from s3formal.lang import ir
from s3formal.lang.resolve import Spec


@dataclass(frozen=True)
class ConstraintResult:
    """Per-state results of one constraint: truth, margin, and whether a bad value (NaN) decided it."""

    holds: torch.Tensor
    margin: torch.Tensor
    bad: torch.Tensor


@dataclass(frozen=True)
class Evaluation:
    """Per-state results of a spec (every tensor is (B,))."""

    holds: torch.Tensor
    margin: torch.Tensor
    in_domain: torch.Tensor
    bad: torch.Tensor
    constraints: Mapping[str, ConstraintResult]
    bad_inputs: Mapping[str, torch.Tensor]
    """For each declared state, object and set: where it holds a NaN (for reporting)."""


@dataclass(frozen=True)
class _Compiled:
    name: str
    margin: Fn
    truth: Fn
    checks: tuple[Callable[[Batch], torch.Tensor], ...]


class CompiledSpec:
    """A spec compiled to batched PyTorch functions (float64 by default).

    >>> cs = CompiledSpec(spec)
    >>> cs.margin(obs, {"hazards": h})       # (B,) differentiable margin rho of the whole spec
    >>> cs.evaluate(obs, {"hazards": h})     # truth, margins, per constraint, in_domain, NaN report

    ``fused=True`` runs the margin through ``torch.compile`` (same results to rounding, fewer passes over
    memory), specialised to each batch size it sees.
    """

    def __init__(self, spec: Spec, dtype: torch.dtype = torch.float64, fused: bool = False) -> None:
        self.spec = spec
        self.dtype = dtype
        comp = FormulaCompiler(dtype)
        keys = [_nan_check_keys(spec, c) for c in spec.constraints]
        check_fn = _check_fn_of(spec)
        self._constraints = tuple(
            _Compiled(c.name, comp.margin(c.formula), comp.truth(c.formula), tuple(map(check_fn, k)))
            for c, k in zip(spec.constraints, keys, strict=True)
        )
        # a constraint that is one comparison (or a chain of them, all strict or all not): its margin is
        # ``b - a`` of ``a <= b`` (or ``a - b`` of ``a >= b``; a chain: the min of its links), whose sign
        # in floating point is the exact comparison's (a difference of two floats is 0 exactly when they
        # are equal): its truth is the margin's sign
        self._single = tuple(_sign_decides(c.formula) for c in spec.constraints)
        # the spec's margin needs each distinct check once (constraints often read the same guarded input)
        self._spec_checks = tuple(map(check_fn, dict.fromkeys(k for ks in keys for k in ks)))
        self._smooth: dict[float, tuple[Fn, ...]] = {}
        self._margins_fn: Callable[[Batch], torch.Tensor] = self._constraint_margins
        self._spec_fn: Callable[[Batch], torch.Tensor] = self._spec_margin
        if fused:
            # static shapes: inductor's code for a fixed batch size is about twice as fast as its dynamic
            # code here; each new batch size compiles once (up to torch's recompile limit)
            self._margins_fn = torch.compile(self._constraint_margins, dynamic=False)
            self._spec_fn = torch.compile(self._spec_margin, dynamic=False)

    # -- inputs ---------------------------------------------------------------------------------------
    def batch(self, obs: Any, objects: Mapping[str, Any] | None = None) -> Batch:
        """Check and normalise inputs (see :func:`s3formal.eval.inputs.make_batch`)."""
        if isinstance(obs, Batch):
            return obs
        return make_batch(self.spec, obs, objects, self.dtype)

    # -- margins --------------------------------------------------------------------------------------
    def _constraint_margins(self, b: Batch) -> torch.Tensor:
        n = b.size
        if not self._constraints:
            return torch.empty(n, 0, dtype=self.dtype)
        cols = []
        for c in self._constraints:
            # every NaN (an atom that read a bad value) becomes -inf, keeping the infinities; then each of
            # the constraint's checks sets -inf where it fails (out of place: no copy of the columns)
            m = torch.broadcast_to(c.margin(b), (n,))
            m = torch.nan_to_num(m, nan=-math.inf, posinf=math.inf, neginf=-math.inf)
            for check in c.checks:
                m = torch.where(check(b), -math.inf, m)
            cols.append(m)
        return torch.stack(cols, dim=-1)

    def _spec_margin(self, b: Batch) -> torch.Tensor:
        # min over constraints, then NaN -> -inf once: the min propagates NaN, and a constraint at -inf
        # makes the spec -inf, so this equals the min of the finished per-constraint margins
        n = b.size
        m = self._constraints[0].margin(b)
        for c in self._constraints[1:]:
            m = torch.minimum(m, c.margin(b))
        m = torch.nan_to_num(torch.broadcast_to(m, (n,)), nan=-math.inf, posinf=math.inf, neginf=-math.inf)
        if self._spec_checks:  # one where over the union of the checks: each one sets -inf
            bad = self._spec_checks[0](b)
            for check in self._spec_checks[1:]:
                bad = bad | check(b)
            m = torch.where(bad, -math.inf, m)
        return m

    def constraint_margins(self, obs: Any, objects: Mapping[str, Any] | None = None) -> torch.Tensor:
        """(B, C): the margin of each constraint, in declaration order; NaN-decided entries are -inf."""
        return self._margins_fn(self.batch(obs, objects))

    def margin(self, obs: Any, objects: Mapping[str, Any] | None = None) -> torch.Tensor:
        """(B,): the margin ``rho`` of the whole spec (the min over constraints; +inf with none)."""
        b = self.batch(obs, objects)
        if not self._constraints:
            return torch.full((b.size,), math.inf, dtype=self.dtype)
        return self._spec_fn(b)

    def smooth_margin(
        self, obs: Any, objects: Mapping[str, Any] | None = None, tau: float = 0.05
    ) -> torch.Tensor:
        """(B,): a smooth lower bound of ``rho`` (soft-min/soft-max with temperature ``tau`` on the NNF).

        Sound: it is never above ``rho``, so a positive smooth margin still implies the spec holds.
        """
        if not tau > 0:
            raise ValueError(f"tau must be > 0, got {tau}")
        b = self.batch(obs, objects)
        fns = self._smooth.get(tau)
        if fns is None:
            comp = FormulaCompiler(self.dtype, tau=tau)
            fns = self._smooth[tau] = tuple(comp.margin(smooth_source(c)) for c in self.spec.constraints)
        cols = [_finish(f(b), k.checks, b, b.size) for f, k in zip(fns, self._constraints, strict=True)]
        if not cols:
            return torch.full((b.size,), math.inf, dtype=self.dtype)
        if len(cols) == 1:
            return cols[0]
        return -tau * torch.logsumexp(-torch.stack(cols, dim=-1) / tau, dim=-1)

    # -- truth and the full report --------------------------------------------------------------------
    def holds(self, obs: Any, objects: Mapping[str, Any] | None = None) -> torch.Tensor:
        """(B,) bool: whether each state satisfies the spec (exact comparisons; NaN reads violate): the
        ``holds`` of :meth:`evaluate`, without its margins, domain and NaN reports."""
        b = self.batch(obs, objects)
        return spec_holds(self.verdicts(b), b.size)

    def verdicts(
        self, b: Batch, margins: dict[str, torch.Tensor] | None = None
    ) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
        """Per constraint: (holds, bad) for a prepared batch, without the rest of :meth:`evaluate`; with
        ``margins``, each constraint's raw margin (NaN not yet -inf) is stored there too."""
        n = b.size
        out = {}
        for c, op in zip(self._constraints, self._single, strict=True):
            raw = torch.broadcast_to(c.margin(b), (n,))
            if margins is not None:
                margins[c.name] = raw
            # a sum that is not NaN has no NaN term: then no NaN test (one pass instead of two)
            clean = not c.checks and not math.isnan(float(raw.sum()))
            bad = torch.zeros(n, dtype=torch.bool) if clean else torch.isnan(raw)
            for check in c.checks:
                bad = bad | torch.broadcast_to(check(b), (n,))
            # the margin is sound (rho > 0 holds, rho < 0 does not): the exact comparisons are needed
            # only where it is 0, so the truth is evaluated only when some state is there
            if op is not None:  # the margin's sign is the truth (NaN: neither)
                holds = raw >= 0 if op == "closed" else raw > 0
            else:
                holds = raw > 0
                zero = raw == 0
                # any() of the bytes: a bool tensor's own any() is many times slower on the CPU
                if n and bool(zero.view(torch.uint8).max()):
                    holds = holds | (zero & torch.broadcast_to(c.truth(b), (n,)))
            out[c.name] = (holds if clean else holds & ~bad, bad)
        return out

    def evaluate(self, obs: Any, objects: Mapping[str, Any] | None = None) -> Evaluation:
        b = self.batch(obs, objects)
        n = b.size
        results: dict[str, ConstraintResult] = {}
        for c in self._constraints:
            raw = torch.broadcast_to(c.margin(b), (n,))
            bad = torch.isnan(raw)
            for check in c.checks:
                bad = bad | torch.broadcast_to(check(b), (n,))
            margin = torch.where(bad, -math.inf, raw)
            truth = torch.broadcast_to(c.truth(b), (n,)) & ~bad
            results[c.name] = ConstraintResult(truth, margin, bad)
        if results:
            holds = torch.stack([r.holds for r in results.values()]).all(dim=0)
            margin = torch.stack([r.margin for r in results.values()]).amin(dim=0)
            bad = torch.stack([r.bad for r in results.values()]).any(dim=0)
        else:
            holds = torch.ones(n, dtype=torch.bool)
            margin = torch.full((n,), math.inf, dtype=self.dtype)
            bad = torch.zeros(n, dtype=torch.bool)
        return Evaluation(holds, margin, in_domain(self.spec, b), bad, results, bad_inputs(self.spec, b))


def _sign_decides(f: ir.Formula) -> str | None:
    """For a comparison (or a chain) whose operators are all non-strict: ``closed`` (it holds exactly when
    its margin is >= 0); all strict: ``open`` (> 0); otherwise None (the margin's sign does not decide)."""
    if not isinstance(f, ir.Compare):
        return None
    strict = {op in ("<", ">") for op in f.ops}
    if len(strict) != 1:
        return None
    return "open" if strict.pop() else "closed"


def spec_holds(verdicts: Mapping[str, tuple[torch.Tensor, torch.Tensor]], n: int) -> torch.Tensor:
    """(n,) bool: the spec holds where every constraint's verdict (from :meth:`CompiledSpec.verdicts`)
    does; everywhere for a spec without constraints."""
    if not verdicts:
        return torch.ones(n, dtype=torch.bool)
    parts = [h for h, _ in verdicts.values()]
    out = parts[0]
    for h in parts[1:]:
        out = out & h
    return out


def _finish(
    m: torch.Tensor, checks: tuple[Callable[[Batch], torch.Tensor], ...], b: Batch, n: int
) -> torch.Tensor:
    """A constraint's raw margin to its reported value: (B,), NaN (an undecidable atom) becomes -inf."""
    m = torch.nan_to_num(torch.broadcast_to(m, (n,)), nan=-math.inf, posinf=math.inf, neginf=-math.inf)
    for check in checks:
        m = torch.where(check(b), -math.inf, m)
    return m


_CheckKey = tuple[str, str]


def _nan_check_keys(spec: Spec, c: Any) -> tuple[_CheckKey, ...]:
    """The explicit NaN checks of ``c``: ``(kind, name)`` of each read whose NaN may not reach its margin."""
    states, objects, sets = unpropagated_reads(c, spec)
    return (
        *(("state", n) for n in states),
        *(("object", n) for n in objects),
        *(("set", n) for n in sets),
    )


def _check_fn_of(spec: Spec) -> Callable[[_CheckKey], Callable[[Batch], torch.Tensor]]:
    def build(key: _CheckKey) -> Callable[[Batch], torch.Tensor]:
        kind, name = key
        if kind == "state":
            s = spec.state(name)
            return _state_check(s.start, s.end)
        return _object_check(name) if kind == "object" else _set_check(name)

    return build


def _state_check(lo: int, hi: int) -> Callable[[Batch], torch.Tensor]:
    return lambda b: torch.isnan(b.obs[:, lo:hi]).any(dim=-1)


def _object_check(name: str) -> Callable[[Batch], torch.Tensor]:
    return lambda b: _any_nan(b.objects[name])


def _set_check(name: str) -> Callable[[Batch], torch.Tensor]:
    return lambda b: _any_nan(b.sets[name].values)


def _any_nan(t: torch.Tensor) -> torch.Tensor:
    return torch.isnan(t).reshape(t.shape[0], -1).any(dim=-1)


def _within(t: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
    ok = torch.ones_like(t, dtype=torch.bool)
    if lo > -math.inf:
        ok = ok & (t >= lo)
    if hi < math.inf:
        ok = ok & (t <= hi)
    return ok & ~torch.isnan(t)


def in_domain(spec: Spec, b: Batch) -> torch.Tensor:
    """(B,) bool: every state component and every object coordinate lies within its declared bounds."""
    n = b.size
    ok = torch.ones(n, dtype=torch.bool)
    for s in spec.states:
        ok = ok & _within(b.obs[:, s.start : s.end], s.lo, s.hi).all(dim=-1)
    for o in spec.objects:
        t = b.objects[o.name]
        ok = ok & torch.broadcast_to(_within(t, o.lo, o.hi).reshape(t.shape[0], -1).all(dim=-1), (n,))
    for st in spec.sets:
        sv = b.sets[st.name]
        inside = _within(sv.values, st.lo, st.hi)
        if inside.ndim == 3:
            inside = inside.all(dim=-1)
        inside = inside | ~sv.mask
        ok = ok & torch.broadcast_to(inside.all(dim=-1), (n,))
    return ok


def bad_inputs(spec: Spec, b: Batch) -> dict[str, torch.Tensor]:
    """For each declared input: (B,) bool, where it holds a NaN."""
    n = b.size
    out: dict[str, torch.Tensor] = {}
    for s in spec.states:
        out[s.name] = torch.isnan(b.obs[:, s.start : s.end]).any(dim=-1)
    for o in spec.objects:
        out[o.name] = torch.broadcast_to(_any_nan(b.objects[o.name]), (n,))
    for st in spec.sets:
        out[st.name] = torch.broadcast_to(_any_nan(b.sets[st.name].values), (n,))
    return out
