"""Closed forms for the convex shapes people write, cut by a box (the domain and the coordinate bounds).

Every function is batched over states (``s`` (B, n); the box ``lo``, ``hi`` (B, n)) and returns the
distance to the shape's set within the box and the nearest point (``inf`` and NaN where the set is empty):

* :func:`project_box`: a box (clip);
* :func:`project_slab_box`: ``a <= w . x <= b`` within the box (a halfspace when ``a = -inf``): the nearest
  point is ``clip(s - lam w)`` for the multiplier ``lam`` where ``w . x`` meets the violated side; ``w . x``
  is piecewise linear in ``lam`` with breakpoints where coordinates saturate, so ``lam`` is exact;
* :func:`project_ball_box`: ``||x[idx] - c|| <= t`` within the box: ``clip((s + mu c) / (1 + mu))`` for the
  ``mu >= 0`` where the norm meets ``t`` (monotone in ``mu``: bisection to the last bit);
* :func:`project_outside_box`: ``||x[idx] - c|| >= t`` within the box: by the optimality conditions, the
  nearest point has some coordinates at box faces and the rest radial to (or away from) the centre on the
  sphere that remains; every such pattern is a candidate (3^K of them for K coordinates).

Strictness: these sets are convex (but the last), so a strict set, when not empty, has the closed set as
its closure and the same distance; emptiness is decided from the box (``empty``) for each shape.
"""

from __future__ import annotations

import itertools
import math

import torch

from s3formal.distance.ops import row_norm

BISECT_ROUNDS = 64


def project_box(s: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The clip (for a nonempty box: where ``lo > hi`` the point is meaningless)."""
    x = torch.clamp(s, lo, hi)
    return row_norm(x - s), x


def box_range(w: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(min, max) of ``w . x`` over the box (0 * inf counts as 0)."""
    a, b = w * lo, w * hi
    a = torch.where(w == 0, 0.0, a)
    b = torch.where(w == 0, 0.0, b)
    return torch.minimum(a, b).sum(-1), torch.maximum(a, b).sum(-1)


def _halfspace_box(
    s: torch.Tensor, w: torch.Tensor, b: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor
) -> torch.Tensor:
    """The nearest point of ``{w . x <= b}`` within the box, for states with ``w . clip(s) > b`` and a
    nonempty set: ``clip(s - lam w)``, ``lam`` found on the breakpoints of the piecewise linear
    ``g(lam) = w . clip(s - lam w)`` (nonincreasing)."""
    safe = torch.where(w == 0, 1.0, w)
    brk = torch.cat([(s - lo) / safe, (s - hi) / safe], dim=-1)
    brk = torch.where(torch.isfinite(brk) & (brk > 0) & (torch.cat([w, w], dim=-1) != 0), brk, 0.0)
    lam = torch.sort(torch.cat([torch.zeros_like(brk[:, :1]), brk], dim=-1), dim=-1).values  # (B, m)
    pts = torch.maximum(
        torch.minimum(s.unsqueeze(1) - lam.unsqueeze(-1) * w.unsqueeze(1), hi.unsqueeze(1)), lo.unsqueeze(1)
    )
    g = (pts * w.unsqueeze(1)).nan_to_num(0.0).sum(-1)  # (B, m)
    below = g <= b.unsqueeze(-1)
    hit = below.any(-1)
    k = torch.where(hit, below.to(torch.int8).argmax(-1), 1).clamp(min=1)
    rows = torch.arange(s.shape[0])
    l0, l1, g0, g1 = lam[rows, k - 1], lam[rows, k], g[rows, k - 1], g[rows, k]
    slope = torch.where(g0 > g1, (g0 - b) / torch.where(g0 > g1, g0 - g1, 1.0), 0.0)
    lam_star = l0 + slope.clamp(0, 1) * (l1 - l0)
    # past the last breakpoint only the coordinates unbounded in the direction of travel move
    free = ((w > 0) & torch.isinf(lo)) | ((w < 0) & torch.isinf(hi))
    rate = torch.where(free, w * w, 0.0).sum(-1)
    last_l, last_g = lam[:, -1], g[:, -1]
    beyond = last_l + (last_g - b).clamp(min=0) / torch.where(rate > 0, rate, 1.0)
    lam_star = torch.where(hit, lam_star, beyond)
    return torch.maximum(torch.minimum(s - lam_star.unsqueeze(-1) * w, hi), lo)


def project_slab_box(
    s: torch.Tensor,
    w: torch.Tensor,
    a: torch.Tensor,
    b: torch.Tensor,
    lo: torch.Tensor,
    hi: torch.Tensor,
    strict: tuple[bool, bool] = (False, False),
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(distance, point, empty) for ``a <= w . x <= b`` (``<`` on a side flagged in ``strict``) in the box.
    ``empty`` is decided exactly from the range of ``w . x`` over the box."""
    gmin, gmax = box_range(w, lo, hi)
    empty = (a > b) | (gmin > b) | (gmax < a)
    empty |= ((gmin >= b) if strict[1] else torch.zeros_like(empty)) | ((gmax <= a) if strict[0] else False)
    if strict[0] and strict[1]:
        empty |= a >= b
    x0 = torch.maximum(torch.minimum(s, hi), lo)
    g0 = (x0 * w).sum(-1)
    up = (g0 > b) & ~empty
    down = (g0 < a) & ~empty
    x = x0
    gs = (s * w).sum(-1)
    wn2 = (w * w).sum(-1)
    for side, target, sign in ((up, b, 1.0), (down, a, -1.0)):
        if not bool(side.any()):
            continue
        # the halfspace's own nearest point, where it lies in the box; else the breakpoint search
        plain = s - ((gs - target) / torch.where(wn2 > 0, wn2, 1.0)).unsqueeze(-1) * w
        fits = ((plain >= lo) & (plain <= hi)).all(-1) & side
        x = torch.where(fits.unsqueeze(-1), plain, x)
        rest = (side & ~fits).nonzero().flatten()
        if len(rest):
            sw = sign * w[rest]
            x = x.index_put((rest,), _halfspace_box(s[rest], sw, sign * target[rest], lo[rest], hi[rest]))
    d = torch.linalg.vector_norm(x - s, dim=-1)
    return torch.where(empty, math.inf, d), torch.where(empty.unsqueeze(-1), math.nan, x), empty


def project_ball_box(
    s: torch.Tensor,
    idx: torch.Tensor,
    centre: torch.Tensor,
    t: torch.Tensor,
    lo: torch.Tensor,
    hi: torch.Tensor,
    strict: bool = False,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(distance, point, empty) for ``||x[idx] - centre||_2 <= t`` (``< t`` when strict) in the box."""
    ys, ls, hs = (torch.gather(v, 1, idx) for v in (s, lo, hi))
    near = torch.maximum(torch.minimum(centre, hs), ls)
    gap = torch.linalg.vector_norm(near - centre, dim=-1)
    empty = (gap >= t) if strict else (gap > t)
    empty |= t < 0
    x = torch.maximum(torch.minimum(s, hi), lo)
    xs = torch.gather(x, 1, idx)
    r = torch.linalg.vector_norm(ys - centre, dim=-1)
    radial = centre + (ys - centre) * (t / torch.where(r > 0, r, 1.0)).clamp(max=1).unsqueeze(-1)
    fits = ((radial >= ls) & (radial <= hs)).all(-1)
    x = torch.where(fits.unsqueeze(-1), x.scatter(1, idx, radial), x)  # the ball's own nearest point
    need = ~fits & (torch.linalg.vector_norm(xs - centre, dim=-1) > t) & ~empty
    if bool(need.any()):
        rows = need.nonzero().flatten()
        y = _ball_bisect(ys[rows], ls[rows], hs[rows], centre[rows], t[rows])
        x = x.index_put((rows,), x[rows].scatter(1, idx[rows], y))
    d = torch.linalg.vector_norm(x - s, dim=-1)
    return torch.where(empty, math.inf, d), torch.where(empty.unsqueeze(-1), math.nan, x), empty


def _ball_bisect(
    ys: torch.Tensor, ls: torch.Tensor, hs: torch.Tensor, centre: torch.Tensor, t: torch.Tensor
) -> torch.Tensor:
    """The selected coordinates of the nearest point of the ball within their box: ``clip(s + nu (c - s))``
    with ``nu = mu / (1 + mu)`` in [0, 1], where ``||clip(...) - c||`` decreases from above ``t`` to below."""
    lo_nu = torch.zeros_like(t)
    hi_nu = torch.ones_like(t)
    for _ in range(BISECT_ROUNDS):
        mid = (lo_nu + hi_nu) / 2
        y = torch.maximum(torch.minimum(ys + mid.unsqueeze(-1) * (centre - ys), hs), ls)
        inside = torch.linalg.vector_norm(y - centre, dim=-1) <= t
        hi_nu = torch.where(inside, mid, hi_nu)
        lo_nu = torch.where(inside, lo_nu, mid)
    return torch.maximum(torch.minimum(ys + hi_nu.unsqueeze(-1) * (centre - ys), hs), ls)


def _outside_enumerate(
    s: torch.Tensor,
    idx: torch.Tensor,
    centre: torch.Tensor,
    t: torch.Tensor,
    lo: torch.Tensor,
    hi: torch.Tensor,
    strict: bool = False,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The face-pattern enumeration of :func:`project_outside_box`."""
    ys, ls, hs = (torch.gather(v, 1, idx) for v in (s, lo, hi))
    k = idx.shape[-1]
    far = torch.maximum((ls - centre).abs(), (hs - centre).abs())
    reach = torch.linalg.vector_norm(far, dim=-1)
    empty = (reach <= t) if strict else (reach < t)
    base = torch.maximum(torch.minimum(s, hi), lo)
    rest = (
        torch.linalg.vector_norm(base - s, dim=-1) ** 2
        - torch.linalg.vector_norm(torch.gather(base, 1, idx) - ys, dim=-1) ** 2
    )  # the other coordinates: clipped, independently
    rest = rest.clamp(min=0)
    best = torch.full_like(t, math.inf)
    point = torch.full_like(ys, math.nan)
    tol = 1e-12 * (1 + t.abs())
    u = ys - centre
    finite_lo, finite_hi = torch.isfinite(ls).any(0), torch.isfinite(hs).any(0)
    for pattern in itertools.product((0, 1, 2), repeat=k):  # 0 free, 1 at lo, 2 at hi
        if any((p == 1 and not finite_lo[i]) or (p == 2 and not finite_hi[i]) for i, p in enumerate(pattern)):
            continue
        fixed = torch.tensor([p != 0 for p in pattern])
        at = torch.where(torch.tensor([p == 1 for p in pattern]), ls, hs)
        r2 = t.clamp(min=0) ** 2 - (torch.where(fixed, at - centre, 0.0) ** 2).sum(-1)
        free_u = torch.where(fixed, 0.0, u)
        fn = torch.linalg.vector_norm(free_u, dim=-1)
        r = r2.clamp(min=0).sqrt()
        direction = free_u / torch.where(fn > 0, fn, 1.0).unsqueeze(-1)
        # the free coordinates: where they are (the sphere inactive), or on the sphere, toward the state
        # or away from it (the only points there that meet the optimality conditions)
        for sign in (0.0, 1.0, -1.0):
            if sign == 0.0:
                y = torch.where(fixed, at, ys)
            else:
                y = torch.where(fixed, at, centre + sign * r.unsqueeze(-1) * direction)
            ok = ((y >= ls - tol.unsqueeze(-1)) & (y <= hs + tol.unsqueeze(-1))).all(-1)
            norm = torch.linalg.vector_norm(y - centre, dim=-1)
            ok &= norm >= t - tol
            if sign != 0.0 and not bool(fixed.all()):
                ok &= ~((fn == 0) & (r > 0))  # the free sphere around the state: below
            if strict and bool(fixed.all()):
                ok &= norm > t + tol  # a vertex on the sphere may be a point the open set never nears
            d = torch.sqrt(((y - ys) ** 2).sum(-1) + rest)
            take = ok & (d < best)
            best = torch.where(take, d, best)
            point = torch.where(take.unsqueeze(-1), y, point)
        degenerate = (fn == 0) & (r > 0) & bool((~fixed).any())
        if bool(degenerate.any()):
            # the state is at the centre of the remaining sphere: all its points are equally near, and
            # the box (connected) meets it exactly when r lies between the box's nearest and farthest
            # distances from the centre in the free coordinates
            near = torch.linalg.vector_norm(
                torch.where(fixed, 0.0, torch.maximum(torch.minimum(centre, hs), ls) - centre), dim=-1
            )
            far_f = torch.linalg.vector_norm(torch.where(fixed, 0.0, far), dim=-1)
            meets = degenerate & (near <= r) & (r <= far_f)
            lower = torch.sqrt(torch.where(fixed, (at - ys) ** 2, 0.0).sum(-1) + r * r + rest)
            best = torch.where(meets & (lower < best), lower, best)
    x = base.scatter(1, idx, torch.where(torch.isnan(point), torch.gather(base, 1, idx), point))
    best = torch.where(empty, math.inf, best)
    x = torch.where((empty | torch.isinf(best)).unsqueeze(-1), math.nan, x)
    return best, x, empty, torch.ones_like(empty)


def project_outside_box(
    s: torch.Tensor,
    idx: torch.Tensor,
    centre: torch.Tensor,
    t: torch.Tensor,
    lo: torch.Tensor,
    hi: torch.Tensor,
    strict: bool = False,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(distance, point, empty, exact) for ``||x[idx] - centre||_2 >= t`` (``> t`` when strict) in the
    box: the radial point where it lies in the box (the nearest point of the whole outside), else the
    enumeration of face patterns. ``exact`` is always true (kept for the callers' uniform interface)."""
    ys, ls, hs = (torch.gather(v, 1, idx) for v in (s, lo, hi))
    u = ys - centre
    r = torch.linalg.vector_norm(u, dim=-1)
    radial = centre + u * (t / torch.where(r > 0, r, 1.0)).clamp(min=1).unsqueeze(-1)
    fits = (r > 0) & ((radial >= ls) & (radial <= hs)).all(-1)
    if strict:  # the open set reaches the radial point from beyond it: that side must be in the box too
        fits &= ((radial > ls) | (u >= 0)).all(-1) & ((radial < hs) | (u <= 0)).all(-1)
    x = torch.maximum(torch.minimum(s, hi), lo).scatter(1, idx, radial)
    d = torch.linalg.vector_norm(x - s, dim=-1)
    empty = torch.zeros_like(fits)
    rest = (~fits).nonzero().flatten()
    if len(rest):
        d2, x2, e2, _ = _outside_enumerate(
            s[rest], idx[rest], centre[rest], t[rest], lo[rest], hi[rest], strict
        )
        d = d.index_put((rest,), d2)
        x = x.index_put((rest,), x2)
        empty = empty.index_put((rest,), e2)
    return d, x, empty, torch.ones_like(fits)
