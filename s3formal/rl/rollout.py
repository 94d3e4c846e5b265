"""The forward model's predictions over a horizon, and their derivatives in the held action, without
autograd: the safety layer's hot path (safety_layer.py).

:func:`s3formal.rl.lookahead.predict_horizon` with System III's frozen model is, per step,
``s_{h+1} = s_h + mu_D + sigma_D * g([n_h, clip(a_h)])`` with ``n_0`` the observed normalised state and
``n_h = norm(s_h)`` the run's observation normaliser (``clip((s - mean) / sqrt(var + eps), -c, c)``), and
``g`` a ReLU MLP. The layer needs it a few times per env step on a handful of rows, where torch's cost per
operation (and autograd's per node) is most of the time. :class:`FrozenRollout` computes the same function
with numpy on the model's current weights (views, no copy), and with it the forward-mode tangents of every
predicted state in the action, ``T_h = d s_h / d a`` ``(A, D)`` per row::

    T_0 = 0,   T_{h+1} = T_h + sigma_D * J_g(x_h) [ norm'(s_h) T_h ; clip'(a_h) da_h/da ]

with ``J_g`` the MLP's Jacobian (the weights times the ReLUs' masks), ``norm'`` the normaliser's
derivative (``1 / sqrt(var + eps)`` where it does not clip; 0 where it does; the observed ``n_0`` is
constant), ``clip'`` 1 inside the action box and on its bounds (torch's convention), and ``da_h/da`` the
identity where step ``h`` holds the action and 0 where it follows another one. The chain rule through the
spec's margin then needs one backward pass through the spec alone (safety_layer.py).

The values equal torch's up to the rounding of a matrix product (float32, another summation order: about
1e-7 relative); ``tests/rl/test_rollout.py`` checks the states and tangents against torch's predictions and
autograd's Jacobian.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from s3formal.rl.model import ForwardModel
from s3formal.rl.normalize import RunningNorm

__all__ = ["FrozenRollout"]


class FrozenRollout:
    """The horizon predictions of ``model`` (on its weights at each call) fed back through ``normalise``
    (None: no normaliser, the raw state), and their tangents in the action."""

    def __init__(self, model: ForwardModel, normalise: RunningNorm | None) -> None:
        if not self.supports(model, normalise):
            raise ValueError("FrozenRollout: needs a Box-action ForwardModel of Linear and ReLU layers")
        self.model, self.normalise = model, normalise
        self.linears = [layer for layer in model.net if isinstance(layer, nn.Linear)]

    @staticmethod
    def supports(model: object, normalise: object) -> bool:
        """Whether ``model`` and ``normalise`` are what this class computes: a :class:`ForwardModel` with
        ``Box`` actions whose net alternates Linear and ReLU layers and ends on a Linear one, and a
        :class:`RunningNorm` or None."""
        if not isinstance(model, ForwardModel) or model.low is None or model.high is None:
            return False
        if normalise is not None and not isinstance(normalise, RunningNorm):
            return False
        layers = list(model.net)
        kinds = [nn.Linear if i % 2 == 0 else nn.ReLU for i in range(len(layers))]
        return len(layers) % 2 == 1 and all(type(x) is k for x, k in zip(layers, kinds, strict=True))

    @classmethod
    def of(cls, model: object, normalise: object) -> FrozenRollout | None:
        """The rollout of ``model`` where :meth:`supports` it, else None (the caller keeps autograd)."""
        if cls.supports(model, normalise):
            return cls(model, normalise)  # type: ignore[arg-type]
        return None

    def _norm(self, s: np.ndarray, grad: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """``norm(s)`` as :class:`RunningNorm` computes it (float64, clipped, then float32), and where
        ``grad`` its derivative per dimension (float32)."""
        nrm = self.normalise
        if nrm is None or not nrm.enabled:
            return s, (np.ones_like(s) if grad else None)
        scale = np.sqrt(nrm.var.numpy() + nrm.eps)
        z = (s.astype(np.float64) - nrm.mean.numpy()) / scale
        out = np.clip(z, -nrm.clip, nrm.clip).astype(np.float32)
        if not grad:
            return out, None
        return out, ((np.abs(z) <= nrm.clip) / scale).astype(np.float32)

    @np.errstate(all="ignore")  # IEEE arithmetic as torch's: a diverged state gives inf / NaN, no warning
    def _run(
        self,
        raw: torch.Tensor,
        norm: torch.Tensor,
        actions: torch.Tensor,
        horizon: int,
        then: torch.Tensor | None,
        held: torch.Tensor | None,
        grad: bool,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        m = self.model
        assert m.low is not None and m.high is not None
        low, high = m.low.numpy(), m.high.numpy()
        weights = [(x.weight.detach().numpy(), x.bias.detach().numpy()) for x in self.linears]
        d_mean, d_std = m.delta_mean.numpy(), m.delta_std.numpy()
        s = raw.detach().float().numpy()
        first = actions.detach().float().reshape(s.shape[0], -1).numpy()
        later = first if then is None else then.detach().float().reshape(s.shape[0], -1).numpy()
        k, a_dim = first.shape
        # d a_h / d a: the identity on steps that hold the action (all of them without a continuation)
        keep = np.ones(k, np.float32) if then is None else np.zeros(k, np.float32)
        if then is not None and held is not None:
            keep = held.numpy().astype(np.float32)
        eye = np.eye(a_dim, dtype=np.float32)
        tangent = np.zeros((k, a_dim, s.shape[1]), np.float32)
        states, tangents = [], []
        for h in range(horizon):
            act = first if h == 0 else later
            if h == 0:
                inp, d_inp = norm.detach().float().numpy(), None  # the observed state: no tangent
            else:
                inp, d_inp = self._norm(s, grad)
            x = np.concatenate([inp, np.clip(act, low, high)], 1)
            if grad:
                inside = ((act >= low) & (act <= high)).astype(np.float32)  # clip'(a_h)
                d_act = eye[None] * inside[:, None, :] * (1.0 if h == 0 else keep[:, None, None])
                d_state = np.zeros_like(tangent) if d_inp is None else d_inp[:, None, :] * tangent
                dx = np.concatenate([d_state, d_act], 2).reshape(k * a_dim, -1)
            for i, (w, b) in enumerate(weights):
                x = x @ w.T + b
                if grad:
                    dx = dx @ w.T
                if i < len(weights) - 1:
                    on = x > 0
                    x = x * on
                    if grad:
                        dx = (dx.reshape(k, a_dim, -1) * on[:, None, :]).reshape(k * a_dim, -1)
            s = (s + d_mean) + d_std * x
            states.append(s)
            if grad:
                tangent = tangent + d_std * dx.reshape(k, a_dim, -1)
                tangents.append(tangent)
        pred = torch.from_numpy(np.concatenate(states, 0))
        return pred, (torch.from_numpy(np.stack(tangents, 0)) if grad else None)

    def states(
        self,
        raw: torch.Tensor,
        norm: torch.Tensor,
        actions: torch.Tensor,
        horizon: int,
        then: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``(H * M, D)``, step-major, as :func:`~s3formal.rl.lookahead.predict_horizon` (float32): ``s_1 =
        f(s, a)``, then ``then`` (None: ``actions`` held)."""
        return self._run(raw, norm, actions, horizon, then, None, grad=False)[0]

    def tangents(
        self,
        raw: torch.Tensor,
        norm: torch.Tensor,
        actions: torch.Tensor,
        horizon: int,
        then: torch.Tensor | None = None,
        held: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`states` and their tangents ``(H, M, A, D)``: ``[h, m, i] = d s_{h+1}[m] / d actions[m, i]``.
        With a continuation ``then`` the later steps depend on the action only on the rows ``held`` ``(M,)``
        (the continuation is the action itself there); None: on none of them."""
        pred, tangent = self._run(raw, norm, actions, horizon, then, held, grad=True)
        assert tangent is not None
        return pred, tangent
