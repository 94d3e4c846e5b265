"""The exact projection of one state onto a polytope ``{x : A x <= b}`` (rows may be strict), in numpy.

Least-distance programming (Lawson and Hanson, *Solving Least Squares Problems*, ch. 23): with
``z = x - s`` the problem is ``min ||z|| s.t. G z >= h`` (``G = -A``, ``h = A s - b``), whose solution comes
from one nonnegative least-squares problem ``min ||E u - f||, u >= 0`` with ``E = [G^T; h^T]`` and
``f = e_{n+1}``: the residual ``r = E u - f`` gives ``z = -r[:n] / r[n]``, and ``r = 0`` means the polytope
is empty. The point is then polished on its active rows (a least-norm solve), and kept when it is at least
as feasible.

Strict rows: a convex set ``{A x <= b}`` with some rows strict has, when it is not empty, the closed
polytope as its closure, so the distance is the same. Emptiness is decided by tightening the strict rows
by a relative ``STRICT_MARGIN`` (above the solver's tolerance): the set counts as not empty when that
polytope has a point that satisfies the strict rows strictly in floating point.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
from scipy.optimize import nnls

FEAS_TOL = 1e-9
"""A row counts as satisfied when ``A x - b <= FEAS_TOL * (1 + |b| + ||A|| |x|)``."""
STRICT_MARGIN = 1e-8
"""Strict rows are tightened by this (relative) to decide emptiness: above the solver's tolerance, so a
strict set thinner than this counts as empty."""


def _scale(a: np.ndarray, b: np.ndarray, x: np.ndarray) -> np.ndarray:
    return 1.0 + np.abs(b) + np.linalg.norm(a, axis=1) * float(np.abs(x).max(initial=0.0))


def ldp(s: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """The nearest point of ``{x : a x <= b}`` to ``s`` (None when empty, to the tolerance)."""
    n = s.shape[0]
    if a.shape[0] == 0:
        return s.copy()
    viol = a @ s - b
    if bool((viol <= 0).all()):
        return s.copy()
    norms = np.linalg.norm(a, axis=1)
    scale = np.where(norms > 0, norms, 1.0)
    g, h = -a / scale[:, None], (a @ s - b) / scale  # rows normalised: better conditioned
    e = np.vstack([g.T, h[None, :]])
    f = np.zeros(n + 1)
    f[n] = 1.0
    try:
        u, _ = nnls(e, f, maxiter=50 * (a.shape[0] + n + 1))
    except RuntimeError:  # no convergence: report nothing rather than a wrong point
        return None
    r = e @ u - f
    if abs(r[n]) < 1e-12 or np.linalg.norm(r) < 1e-10:
        return None
    z = -r[:n] / r[n]
    x = s + z
    return _polish(s, a, b, x)


def _polish(s: np.ndarray, a: np.ndarray, b: np.ndarray, x: np.ndarray) -> np.ndarray | None:
    tol = FEAS_TOL * _scale(a, b, x)
    slack = a @ x - b
    if bool((slack > tol).any()):
        return None
    active = slack >= -1e-7 * _scale(a, b, x)
    if bool(active.any()):
        aa, bb = a[active], b[active]
        # the nearest point of the active rows' affine set: s - aa^T y, aa aa^T y = aa s - bb
        y, *_ = np.linalg.lstsq(aa @ aa.T, aa @ s - bb, rcond=None)
        x2 = s - aa.T @ y
        slack2 = a @ x2 - b
        feasible = bool((slack2 <= 1e-12 * _scale(a, b, x2)).all())
        if feasible and np.linalg.norm(x2 - s) <= np.linalg.norm(x - s) * (1 + 1e-9):
            x = x2
    return x


def project(
    s: np.ndarray, a: np.ndarray, b: np.ndarray, strict: np.ndarray
) -> tuple[float, np.ndarray | None]:
    """(distance, nearest point of the closure) for ``{a x <= b}`` with ``strict`` rows ``<``; ``inf`` and
    None when the set is empty."""
    x = ldp(s, a, b)
    if x is None:
        return math.inf, None
    if bool(strict.any()):
        sx = a[strict] @ x - b[strict]
        if not bool((sx < -FEAS_TOL * _scale(a, b, x)[strict]).all()):  # not clearly inside: rounding
            tight = b - np.where(strict, STRICT_MARGIN * _scale(a, b, x), 0.0)
            inner = ldp(s, a, tight)
            if inner is None or not bool((a[strict] @ inner - b[strict] < 0).all()):  # in floating point
                return math.inf, None
    return float(np.linalg.norm(x - s)), x


def project_with_balls(
    s: np.ndarray, a: np.ndarray, b: np.ndarray, balls: list[tuple[np.ndarray, np.ndarray, float]]
) -> tuple[float, np.ndarray | None]:
    """(distance, nearest point) for ``{a x <= b}`` intersected with 2-norm balls ``||x[idx] - c|| <= t``,
    by cvxpy (Clarabel at tight tolerances); ``inf`` and None when empty, NaN and None when unsolved."""
    import cvxpy as cp

    x = cp.Variable(s.shape[0])
    cons = [a @ x <= b] if a.shape[0] else []
    cons += [cp.norm(x[idx] - c, 2) <= t for idx, c, t in balls]
    prob = cp.Problem(cp.Minimize(cp.norm(x - s, 2)), cons)
    status = _solve(prob)
    if status == "optimal" and x.value is not None:
        point = np.asarray(x.value, dtype=float)
        return float(np.linalg.norm(point - s)), point
    return (math.inf, None) if status == "infeasible" else (math.nan, None)


def _solve(prob: Any) -> str:
    """Solve a cvxpy problem with each installed solver and option set in turn, until one says
    ``optimal`` or ``infeasible``; ``failed`` when none does."""
    import cvxpy as cp

    from s3formal.distance import convex

    tries = [(name, o) for name in convex.SOLVERS for o in convex.OPTIONS.get(name, ({},))]
    for name, options in tries:
        if name not in cp.installed_solvers():
            continue
        try:
            with warnings.catch_warnings():  # an inaccurate solution is judged by its status
                warnings.simplefilter("ignore", UserWarning)
                prob.solve(solver=name, **options)
        except cp.error.SolverError:
            continue
        if prob.status == cp.OPTIMAL:
            return "optimal"
        if prob.status == cp.INFEASIBLE:
            return "infeasible"
    return "failed"


def interior_margin(
    a: np.ndarray,
    b: np.ndarray,
    strict: np.ndarray,
    balls: list[tuple[np.ndarray, np.ndarray, float, bool]],
) -> float:
    """How deep inside its strict parts the set ``{a x <= b}`` with 2-norm balls ``||x[idx] - c|| <= t``
    (``(idx, c, t, strict)``) can be: the largest ``tau <= 1`` with every strict row and ball met with
    slack ``tau`` (rows normalised), the others as they are, by cvxpy. The open set is not empty exactly
    when this is positive. ``-inf`` when even the closure is empty, NaN when unsolved."""
    import cvxpy as cp

    x, tau = cp.Variable(a.shape[1]), cp.Variable()
    norms = np.linalg.norm(a, axis=1)
    slack = np.where(strict, norms, 0.0)
    cons = [a @ x + slack * tau <= b, tau <= 1] if a.shape[0] else [tau <= 1]
    cons += [cp.norm(x[idx] - c, 2) + (tau if open_ else 0) <= t for idx, c, t, open_ in balls]
    prob = cp.Problem(cp.Maximize(tau), cons)
    status = _solve(prob)
    if status == "optimal" and tau.value is not None:
        return float(tau.value)
    return -math.inf if status == "infeasible" else math.nan
