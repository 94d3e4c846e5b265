"""Exact distance to a convex disjunct with cvxpy: one DPP problem per disjunct, solved for many states.

For a chunk of ``C`` states the problem is

    minimise  sum_i ||x_i - s_i||_2   subject to  every atom of the disjunct at x_i,  x_i in the domain,

with the states ``s_i`` and the layout as parameters. The problem separates by state, so its optimum
minimises each term: the distance of state ``i`` is ``||x_i - s_i||``. Building the problem (and cvxpy's
canonicalisation) happens once per disjunct and chunk size; each call only sets parameter values, and one
solve serves ``C`` states, which removes cvxpy's per-solve overhead. cvxpy's own curvature rules (DCP, with
DPP for parameters) decide whether a disjunct is convex; :class:`NotConvex` otherwise.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from s3formal.errors import SolverError
from s3formal.lang import ir

SOLVERS = ("CLARABEL", "SCS")
OPTIONS: dict[str, tuple[dict[str, Any], ...]] = {
    # tight tolerances first (distances are promised to 1e-9), then the solver's defaults
    "CLARABEL": (
        {
            "tol_gap_abs": 1e-12,
            "tol_gap_rel": 1e-12,
            "tol_feas": 1e-12,
            "tol_ktratio": 1e-10,
            "max_iter": 400,
        },
        {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "max_iter": 400},
        {},
    ),
    "SCS": ({"max_iters": 2000},),  # a fallback, bounded: its answer is checked against the set anyway
}
CERTIFIED = {"CLARABEL": 2}
"""How many of a solver's option sets (the first ones) are tight enough for an exact distance (1e-9);
an answer found only with the later ones is a solver's approximation, not certified."""


class NotConvex(Exception):
    """The disjunct is not DCP/DPP in the state (or uses a construct the translation does not cover)."""


@dataclass
class _Problem:
    problem: Any
    x: Any
    s: Any
    params: dict[tuple[str, int], Any]


class ConvexDisjunct:
    """A convex disjunct over state coordinates ``cols``, solved in chunks of ``chunk`` states."""

    def __init__(
        self,
        atoms: Sequence[ir.Compare],
        cols: Sequence[int],
        bounds: Sequence[tuple[float, float]],
        chunk: int = 64,
        label: str = "the formula",
    ) -> None:
        self.atoms = tuple(atoms)
        self.label = label
        self.cols = list(cols)
        self.bounds = list(bounds)
        self.chunk = chunk
        self._problems: dict[int, _Problem] = {}
        self._col_of = {c: i for i, c in enumerate(self.cols)}
        self._build(chunk)  # fail early (NotConvex) before any solve

    # -- translation ----------------------------------------------------------------------------------
    def _build(self, c: int) -> _Problem:
        if c in self._problems:
            return self._problems[c]
        import cvxpy as cp

        n = len(self.cols)
        x = cp.Variable((c, n))
        s = cp.Parameter((c, n))
        params: dict[tuple[str, int], Any] = {}
        cons = []
        for a in self.atoms:
            lo, hi = (a.args[0], a.args[1]) if a.ops[0] in ("<", "<=") else (a.args[1], a.args[0])
            cons.append(self._expr(lo, x, params, c) <= self._expr(hi, x, params, c))
        for i, (lo_b, hi_b) in enumerate(self.bounds):
            if lo_b > -math.inf:
                cons.append(x[:, i] >= lo_b)
            if hi_b < math.inf:
                cons.append(x[:, i] <= hi_b)
        objective = cp.Minimize(cp.sum(cp.norm(x - s, 2, axis=1)))
        prob = cp.Problem(objective, cons)
        if not prob.is_dcp(dpp=True):  # type: ignore[call-arg]  # cvxpy's stubs lag its signature
            raise NotConvex("not DCP/DPP in the state")
        built = _Problem(prob, x, s, params)
        self._problems[c] = built
        return built

    def _expr(self, e: ir.Expr, x: Any, params: dict[tuple[str, int], Any], c: int) -> Any:  # noqa: C901
        import cvxpy as cp

        def go(f: ir.Expr) -> Any:
            return self._expr(f, x, params, c)

        if isinstance(e, ir.Num):
            return e.value
        if isinstance(e, ir.StateRef):
            start = self._col_of[e.start]
            return x[:, start] if e.stop is None else x[:, start : start + e.stop - e.start]
        if isinstance(e, ir.ObjectRef | ir.ElemRef):
            key = (e.name, -1) if isinstance(e, ir.ObjectRef) else (e.set_name, e.index)
            if key not in params:
                params[key] = cp.Parameter((c, e.dim) if e.dim else (c,))
            return params[key]
        if isinstance(e, ir.Vector):
            items = [go(i) for i in e.items]
            items = [np.full(c, v) if isinstance(v, float) else v for v in items]
            return cp.vstack(items).T
        if isinstance(e, ir.Index):
            return go(e.base)[:, e.index]
        if isinstance(e, ir.Neg):
            return -go(e.arg)
        if isinstance(e, ir.Pow):
            if e.exp % 2 == 1 and e.exp > 1:
                # cvxpy's power(x, 3) is x^3 only for x >= 0 (it adds that domain): an odd power keeps
                # its sign, so it is not translated
                raise NotConvex("an odd power")
            return cp.power(go(e.base), e.exp)
        if isinstance(e, ir.BinOp):
            lhs, rhs = go(e.lhs), go(e.rhs)
            if e.op == "+":
                return lhs + rhs
            if e.op == "-":
                return lhs - rhs
            if e.op == "/":
                return lhs / rhs
            if isinstance(lhs, float) or isinstance(rhs, float):
                return lhs * rhs
            return cp.multiply(_col(lhs, rhs), _col(rhs, lhs))
        if isinstance(e, ir.Call):
            if e.func == "norm":
                arg = go(e.args[0])
                p = math.inf if isinstance(e.args[1], ir.Inf) else e.args[1].value  # type: ignore[attr-defined]
                if len(arg.shape) == 1:
                    return cp.abs(arg)
                order: Any = "inf" if math.isinf(p) else p
                return cp.norm(arg, order, axis=1)
            args = [go(a) for a in e.args]
            if e.func == "abs":
                return cp.abs(args[0])
            if e.func == "dot":
                return cp.sum(cp.multiply(args[0], args[1]), axis=1)
            op = cp.minimum if e.func == "min" else cp.maximum
            return op(*args)
        raise NotConvex(f"cannot translate {type(e).__name__}")

    @property
    def param_keys(self) -> list[tuple[str, int]]:
        """The layout values the problem reads: (object name, -1) or (set name, element index)."""
        return list(next(iter(self._problems.values())).params)

    # -- solving --------------------------------------------------------------------------------------
    def solve(self, s: np.ndarray, layout: dict[tuple[str, int], np.ndarray]) -> np.ndarray:
        """Distances (len(s),) for states ``s`` (m, n); ``layout`` maps each parameter key to (m[, K])."""
        return self.solve_points(s, layout)[0]

    def solve_points(
        self, s: np.ndarray, layout: dict[tuple[str, int], np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Distances (m,) and the nearest points (m, n) (NaN rows where infeasible)."""
        dist, points, _ = self.solve_certified(s, layout)
        return dist, points

    def solve_certified(
        self, s: np.ndarray, layout: dict[tuple[str, int], np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distances, nearest points, and per state whether the solver met the tight tolerances
        (:data:`CERTIFIED`)."""
        dist = np.empty(s.shape[0])
        points = np.empty(s.shape)
        certified = np.empty(s.shape[0], dtype=bool)
        for start in range(0, s.shape[0], self.chunk):
            stop = min(start + self.chunk, s.shape[0])
            part = {k: v[start:stop] for k, v in layout.items()}
            dist[start:stop], points[start:stop], certified[start:stop] = self._solve_chunk(
                s[start:stop], part
            )
        return dist, points, certified

    def _solve_chunk(
        self, s: np.ndarray, layout: dict[tuple[str, int], np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        m = s.shape[0]
        c = self.chunk if m > 1 else 1
        prob = self._build(c)
        pad = c - m  # pad with copies of the last state; their results are dropped
        prob.s.value = np.concatenate([s, np.repeat(s[-1:], pad, axis=0)]) if pad else s
        for key, param in prob.params.items():
            v = layout[key]
            param.value = np.concatenate([v, np.repeat(v[-1:], pad, axis=0)]) if pad else v
        try:
            status, tight = self._run(prob)
        except SolverError as err:
            state = np.array2string(s[0], precision=6, separator=", ")
            raise SolverError(f"{self.label}: distance of the state {state}: {err}") from None
        if status == "infeasible":
            if c == 1:
                return np.array([math.inf]), np.full((1, s.shape[1]), math.nan), np.array([tight])
            # one infeasible state makes the whole chunk infeasible: find which, one state at a time
            rows = [
                self._solve_chunk(s[i : i + 1], {k: v[i : i + 1] for k, v in layout.items()})
                for i in range(m)
            ]
            return tuple(np.concatenate([r[j] for r in rows]) for j in range(3))  # type: ignore[return-value]
        x = np.asarray(prob.x.value)[:m]
        return np.linalg.norm(x - s, axis=1), x, np.full(m, tight)

    def _run(self, prob: _Problem) -> tuple[str, bool]:
        """The status (``optimal`` or ``infeasible``) and whether tight tolerances gave it."""
        import cvxpy as cp

        last = ""
        for solver in SOLVERS:
            if solver not in cp.installed_solvers():
                continue
            for level, options in enumerate(OPTIONS.get(solver, ({},))):
                tight = level < CERTIFIED.get(solver, 0)
                try:
                    with warnings.catch_warnings():  # an inaccurate solution is judged by its status
                        warnings.simplefilter("ignore", UserWarning)
                        prob.problem.solve(solver=solver, **options)
                except cp.error.SolverError as err:
                    last = f"{solver}: {err}"
                    continue
                status = prob.problem.status
                if status == cp.OPTIMAL:
                    return "optimal", tight
                if status == cp.INFEASIBLE:
                    return "infeasible", tight
                last = f"{solver}: status {status}"
        raise SolverError(f"no solver could compute the distance ({last})")


def _col(a: Any, other: Any) -> Any:
    """Broadcast a (C,) real against a (C, K) vector in an elementwise product."""
    import cvxpy as cp

    if len(a.shape) == 1 and len(other.shape) == 2:
        return cp.reshape(a, (a.shape[0], 1), order="C") @ np.ones((1, other.shape[1]))
    return a
