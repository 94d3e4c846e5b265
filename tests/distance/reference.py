"""An independent reference for ``dist(F, s)``: random small specs, dense sampling with local refinement (an
upper bound of the distance, from points the evaluator's *truth* accepts), and Z3 over exact rationals for
'is there a satisfying state within ``r``' (both directions of the distance, to a tolerance).

Nothing here uses the distance engine: samples are judged by :meth:`CompiledSpec.holds`, and Z3 encodes
the formula from the IR (:mod:`s3formal.check.encode`), exactly.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from fractions import Fraction

import torch
import z3

from s3formal.check.encode import Encoder, build_domain, const, solver
from s3formal.eval.evaluator import CompiledSpec
from s3formal.lang.resolve import Spec

F64 = torch.float64


def _num(r: random.Random, lo: float = -2.0, hi: float = 2.0) -> float:
    return round(r.uniform(lo, hi) * 8) / 8


def _fmt(v: float) -> str:
    return repr(float(v))


@dataclass
class Case:
    text: str
    objects: dict[str, object]
    states: list[list[float]]


class SpecGen:
    """Random small specs over ``x = obs[0]`` and ``p = obs[1:3]`` (domains that may cut the atoms),
    an object ``g : vec2``, a real ``k`` and a set ``hs : vec2[*]``."""

    def __init__(self, seed: int) -> None:
        self.r = random.Random(seed)

    def scalar(self, depth: int = 0) -> str:
        r = self.r
        c = lambda: _fmt(_num(r))  # noqa: E731
        lin = [f"{c()} * x + {c()}", f"p[0] - {c()}", f"p[1] + {c()} * p[0]", "x - p[1]", "x", "p[0]"]
        shapes = [
            lambda: r.choice(lin),
            lambda: f"norm(p - g, {r.choice(['1', '2', 'inf'])})",
            lambda: f"norm(p, {r.choice(['1', '2', 'inf'])})",
            lambda: f"abs(x - {c()})",
            lambda: "x * p[0]",
            lambda: f"x ^ {r.choice([2, 3])}",
            lambda: "p[0] ^ 3",
            lambda: f"{r.choice(['min', 'max'])}({r.choice(lin)}, {r.choice(lin)})",
            lambda: f"(2 * p)[{r.randint(0, 1)}]",
            lambda: f"([1, 1] + p)[{r.randint(0, 1)}]",
            lambda: f"(p - g)[{r.randint(0, 1)}]",
            lambda: "k * x",
            lambda: "x",
            lambda: f"dot(p, g) + {c()} * x",
            lambda: f"norm([x, p[0]] - g, {r.choice(['1', 'inf'])})",
        ]
        return r.choice(shapes)()

    def atom(self) -> str:
        r = self.r
        op = r.choice(["<", "<=", ">", ">="])
        rhs = _fmt(_num(r, -1.5, 2.5)) if r.random() < 0.7 else self.scalar()
        if r.random() < 0.1:
            lo, hi = sorted([_num(r), _num(r)])
            return f"{_fmt(lo)} {'<' if r.random() < 0.5 else '<='} {self.scalar()} <= {_fmt(hi)}"
        if r.random() < 0.05:
            return "x < x" if r.random() < 0.5 else "abs(x) < x"
        return f"{self.scalar()} {op} {rhs}"

    def formula(self, depth: int) -> str:
        r = self.r
        if depth == 0 or r.random() < 0.35:
            if r.random() < 0.12:
                body = r.choice(
                    ["norm(p - h) >= 0.5", "(2 * h)[0] <= 3", "norm(p - h, inf) > 0.25", "p[0] - h[1] < x"]
                )
                return f"({r.choice(['forall', 'forall', 'exists'])} h in hs: {body})"
            return self.atom()
        conn = r.choice(["and", "or", "or", "->", "<->"])
        a, b = self.formula(depth - 1), self.formula(depth - 1)
        if r.random() < 0.1:
            return f"(not (({a}) {conn} ({b})))"
        return f"(({a}) {conn} ({b}))"

    def domain(self) -> str:
        r = self.r
        if r.random() < 0.4:
            return ""
        lo = _num(r, -2.5, 0.5)
        hi = lo + abs(_num(r, 0.25, 3.0))
        return f" in [{_fmt(lo)}, {_fmt(hi)}]"

    def case(self, n_states: int = 2) -> Case:
        r = self.r
        text = (
            f"state x = obs[0]{self.domain()}\nstate p = obs[1:3]{self.domain()}\n"
            "object g : vec2\nobject k : real\nobjects hs : vec2[*]\n"
            f"constraint c : {self.formula(2)}\n"
        )
        hs = [[_num(r), _num(r)] for _ in range(r.randint(0, 3))]
        if hs and r.random() < 0.1:
            hs[-1][r.randint(0, 1)] = math.nan
        objects: dict[str, object] = {"g": [_num(r), _num(r)], "k": _num(r), "hs": hs}
        states = [[_num(r, -3, 3) for _ in range(3)] for _ in range(n_states)]
        if r.random() < 0.05:
            states[0][r.randint(0, 2)] = math.nan
        return Case(text, objects, states)


def mentioned_cols(spec: Spec) -> list[int]:
    c = spec.constraints[0]
    return [k for name in c.states for k in range(spec.state(name).start, spec.state(name).end)]


def sampled_upper_bound(
    spec: Spec, objects: dict[str, object], state: list[float], n: int = 3000, seed: int = 0
) -> float:
    """The distance to the nearest satisfying point found by sampling (in the domain box, or [-6, 6] where
    unbounded) and refinement along the segment toward the state: an upper bound of ``dist``."""
    cs = CompiledSpec(spec)
    cols = mentioned_cols(spec)
    if not cols:
        return math.inf
    gen = torch.Generator().manual_seed(seed)
    s = torch.tensor(state, dtype=F64)
    lo = torch.tensor([max(_bound(spec, k)[0], -6.0) for k in cols], dtype=F64)
    hi = torch.tensor([min(_bound(spec, k)[1], 6.0) for k in cols], dtype=F64)
    pts = s.repeat(n, 1)
    pts[:, cols] = lo + (hi - lo) * torch.rand(n, len(cols), generator=gen, dtype=F64)
    ok = cs.holds(pts, objects)
    if not bool(ok.any()):
        return math.inf
    good = pts[ok]
    d = torch.linalg.vector_norm(good[:, cols] - s[cols], dim=-1)
    best = float(d.min())
    for i in d.argsort()[:8].tolist():  # pull the nearest ones toward the state by bisection
        x = good[i]
        a, b = 0.0, 1.0
        for _ in range(40):
            mid = (a + b) / 2
            y = (s + mid * (x - s)).unsqueeze(0)
            inside = bool(((y[0, cols] >= lo) & (y[0, cols] <= hi)).all())
            if inside and bool(cs.holds(y, objects)[0]):
                b = mid
            else:
                a = mid
        y = s + b * (x - s)
        inside = bool(((y[cols] >= lo) & (y[cols] <= hi)).all())
        if inside and bool(cs.holds(y.unsqueeze(0), objects)[0]):
            best = min(best, float(torch.linalg.vector_norm(y[cols] - s[cols])))
    return best


def _bound(spec: Spec, col: int) -> tuple[float, float]:
    for sv in spec.states:
        if sv.start <= col < sv.end:
            return sv.lo, sv.hi
    return -math.inf, math.inf


def _rat(v: float) -> z3.ArithRef:
    return const(Fraction(v))


def within(spec: Spec, objects: dict[str, object], state: list[float], radius: float | None) -> str:
    """Z3's answer to 'is there a state in the domain satisfying the constraint within ``radius``' (None:
    at any distance): ``sat``, ``unsat`` or ``unknown``. The layout is fixed to ``objects``."""
    hs = objects.get("hs", [])
    if any(math.isnan(v) for e in hs for v in e):  # type: ignore[attr-defined]
        hs = []  # not read by the constraint (the caller checks NaN reads itself)
    d = build_domain(spec, {"hs": len(hs)})  # type: ignore[arg-type]
    enc = Encoder(d)
    s = solver(1.0)
    s.add(*d.state_bounds())
    g = objects["g"]
    s.add(*[v == _rat(float(x)) for v, x in zip(d.objects["g"], g, strict=True)])  # type: ignore[arg-type]
    s.add(d.objects["k"][0] == _rat(float(objects["k"])))  # type: ignore[arg-type]
    for elem, val in zip(d.sets["hs"], hs, strict=True):  # type: ignore[arg-type]
        s.add(*[v == _rat(float(x)) for v, x in zip(elem, val, strict=True)])
    s.add(enc.formula(spec.constraints[0].formula))
    s.add(*enc.aux_defs)
    if radius is not None:
        cols = mentioned_cols(spec)
        xs = []
        for name in spec.constraints[0].states:
            xs += d.states[name]
        sq = [(v - _rat(state[k])) * (v - _rat(state[k])) for v, k in zip(xs, cols, strict=True)]
        s.add(z3.Sum(sq) <= _rat(radius) * _rat(radius))
    return str(s.check())
