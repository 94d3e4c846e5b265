"""The outside of a cone, exactly: ``||y|| >= l(x)`` (or ``>``) with ``y = x[idx] + off`` selecting ``K``
coordinates and ``l(x) = w . x + c`` affine, as in ``1.75 * w < norm(a) - 1``.

Since ``||y|| = max u . y`` over unit vectors ``u``, the set is the union of the halfspaces
``H_u = {x : u . (x[idx] + off) - w . x - c >= 0}``, whose normal is ``n_u = A^T u - w`` (``A`` the
selection, so ``||n_u||^2 = 1 - 2 u . w[idx] + ||w||^2``). From a violated state ``s`` (``y0 = s[idx] + off``,
``L = l(s) > ||y0||``)::

    dist(s) = min over unit u of  f(u) = (L - u . y0) / ||n_u||

``f`` depends on ``u`` only through ``u . y0`` (larger is better) and ``u . w[idx]`` (smaller is better), so a
minimiser lies on the unit circle of the plane spanned by ``y0`` and ``w[idx]`` (any plane containing them,
when they are parallel): ``u = cos(phi) e1 + sin(phi) e2``. On it ``f' = h / ||n_u||^3`` with ``h`` a
trigonometric polynomial of degree 2, so the stationary angles are among the (at most four) roots of a
quartic in ``z = exp(i phi)``: its coefficients come exactly from eight samples of ``h`` (a discrete Fourier
transform), its roots from the companion matrix, each polished by Newton steps on ``h``; a grid of angles
(also polished) backs them up where the quartic degenerates. Every angle gives a point of the set (the
nearest point of its ``H_u``, on the cone's boundary), so the minimum is never below the distance, and it
is the distance when a stationary angle is among the candidates.

The open set (``>``) is never empty (``||y||`` outgrows any affine ``l`` along some direction) and its
closure is the closed one: the same distance.
"""

from __future__ import annotations

import math

import torch

from s3formal.distance.ops import row_dot, row_norm, row_sum

GRID = 64
NEWTON = 4


def _basis(y0: torch.Tensor, vy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Orthonormal ``e1, e2`` (B, K) of a plane containing ``y0`` and ``vy`` (``e2 = 0`` when ``K = 1``)."""
    k = y0.shape[-1]
    r0, rv = row_norm(y0), row_norm(vy)
    unit0 = torch.zeros_like(y0)
    unit0[:, 0] = 1.0
    e1 = torch.where(
        (r0 > 0).unsqueeze(-1),
        y0 / torch.where(r0 > 0, r0, 1.0).unsqueeze(-1),
        torch.where((rv > 0).unsqueeze(-1), vy / torch.where(rv > 0, rv, 1.0).unsqueeze(-1), unit0),
    )
    if k == 1:
        return e1, torch.zeros_like(e1)
    g = vy - row_dot(vy, e1).unsqueeze(-1) * e1
    gn = row_norm(g)
    # vy along e1 (or 0): any unit vector orthogonal to e1, from the axis least aligned with it
    j = e1.abs().argmin(-1, keepdim=True)
    axis = torch.zeros_like(e1).scatter(1, j, 1.0)
    alt = axis - torch.gather(e1, 1, j) * e1
    alt = alt / row_norm(alt).unsqueeze(-1)
    ok = gn > 1e-12 * (1 + rv)
    e2 = torch.where(ok.unsqueeze(-1), g / torch.where(ok, gn, 1.0).unsqueeze(-1), alt)
    return e1, e2


class _Circle:
    """``f`` and ``h`` on the circle ``u = cos(phi) e1 + sin(phi) e2`` (angles (B, M))."""

    def __init__(self, y0: torch.Tensor, vy: torch.Tensor, level: torch.Tensor, big_c: torch.Tensor) -> None:
        self.e1, self.e2 = _basis(y0, vy)
        self.a1, self.a2 = row_dot(y0, self.e1), row_dot(y0, self.e2)
        self.b1, self.b2 = row_dot(vy, self.e1), row_dot(vy, self.e2)
        self.level, self.big_c = level, big_c

    def parts(self, phi: torch.Tensor) -> tuple[torch.Tensor, ...]:
        cos, sin = torch.cos(phi), torch.sin(phi)
        a = self.a1.unsqueeze(-1) * cos + self.a2.unsqueeze(-1) * sin
        b = self.b1.unsqueeze(-1) * cos + self.b2.unsqueeze(-1) * sin
        da = -self.a1.unsqueeze(-1) * sin + self.a2.unsqueeze(-1) * cos
        db = -self.b1.unsqueeze(-1) * sin + self.b2.unsqueeze(-1) * cos
        num = self.level.unsqueeze(-1) - a
        den = self.big_c.unsqueeze(-1) - 2 * b  # ||n_u||^2
        return a, b, da, db, num, den

    def f(self, phi: torch.Tensor) -> torch.Tensor:
        _, _, _, _, num, den = self.parts(phi)
        return torch.where(den > 0, num / torch.sqrt(den.clamp(min=1e-300)), math.inf)

    def h(self, phi: torch.Tensor) -> torch.Tensor:
        _, _, da, db, num, den = self.parts(phi)
        return -da * den + num * db

    def newton(self, phi: torch.Tensor) -> torch.Tensor:
        for _ in range(NEWTON):
            a, b, da, db, num, den = self.parts(phi)
            h = -da * den + num * db
            dh = a * den + da * db - num * b
            step = torch.where(dh != 0, h / torch.where(dh != 0, dh, 1.0), 0.0).clamp(-0.5, 0.5)
            phi = phi - step.nan_to_num(0.0)
        return phi

    def roots(self) -> torch.Tensor:
        """The angles of the roots of ``z^2 h`` (a quartic in ``z = exp(i phi)``); NaN where it
        degenerates."""
        theta = torch.arange(8, dtype=self.a1.dtype) * (2 * math.pi / 8)
        samples = self.h(theta.expand(self.a1.shape[0], -1))
        coef = torch.fft.fft(samples.to(torch.complex128), dim=-1) / 8  # c_k at index k mod 8
        poly = torch.stack([coef[:, 6], coef[:, 7], coef[:, 0], coef[:, 1], coef[:, 2]], dim=-1)  # z^0..z^4
        lead = poly[:, 4]
        scale = poly.abs().amax(-1)
        fine = lead.abs() > 1e-10 * scale
        monic = poly[:, :4] / torch.where(fine, lead, 1.0).unsqueeze(-1)
        comp = torch.zeros(poly.shape[0], 4, 4, dtype=torch.complex128)
        comp[:, 1, 0] = comp[:, 2, 1] = comp[:, 3, 2] = 1.0
        comp[:, :, 3] = -monic
        comp = torch.where(fine.view(-1, 1, 1) & torch.isfinite(comp.abs()), comp, 0.0)
        z = torch.linalg.eigvals(comp)
        return torch.where(fine.unsqueeze(-1), torch.angle(z).to(self.a1.dtype), math.nan)


def project_outside_cone(
    s: torch.Tensor,
    idx: torch.Tensor,
    off: torch.Tensor,
    w: torch.Tensor,
    c: torch.Tensor,
    strict: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(distance, nearest point) of ``||s[idx] + off|| >= w . s + c`` (``>`` when strict: the same
    closure); ``s`` (B, n), ``idx`` and ``off`` (B, K), ``w`` (B, n), ``c`` (B,). The nearest point lies on
    the cone's boundary (for a strict atom: the boundary of its set, approached from inside)."""
    n_rows = s.shape[0]
    idx, off, w = (t.expand(n_rows, -1) for t in (idx, off, w))
    c = c.expand(n_rows)
    y0 = torch.gather(s, 1, idx) + off
    vy = torch.gather(w, 1, idx)
    level = row_dot(s, w) + c
    holds = (row_norm(y0) > level) if strict else (row_norm(y0) >= level)
    circle = _Circle(y0, vy, level, 1 + row_sum(w * w))
    if idx.shape[-1] == 1:
        cands = torch.tensor([0.0, math.pi], dtype=s.dtype).expand(n_rows, -1)
    else:
        grid = torch.arange(GRID, dtype=s.dtype) * (2 * math.pi / GRID)
        roots = circle.roots()
        start = torch.cat([grid.expand(n_rows, -1), torch.where(torch.isnan(roots), 0.0, roots)], dim=-1)
        cands = torch.cat([start, circle.newton(start)], dim=-1)
    vals = circle.f(cands)
    best = vals.nan_to_num(math.inf).argmin(-1, keepdim=True)
    phi = torch.gather(cands, 1, best)
    u = torch.cos(phi) * circle.e1 + torch.sin(phi) * circle.e2  # (B, K)
    normal = torch.zeros_like(s).scatter(1, idx, u) - w  # n_u
    num = level - row_dot(y0, u)
    nn = row_sum(normal * normal)
    point = s + (num / torch.where(nn > 0, nn, 1.0)).unsqueeze(-1) * normal
    dist = num / torch.sqrt(torch.where(nn > 0, nn, 1.0))
    dist = torch.where(nn > 0, dist, math.inf)
    dist = torch.where(holds, 0.0, dist)
    point = torch.where(holds.unsqueeze(-1), s, torch.where(torch.isinf(dist).unsqueeze(-1), math.nan, point))
    return dist, point
