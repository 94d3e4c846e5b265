"""System III's forward model ``f(s_t, a_t) -> s_{t+1}``, and the running-moments merge it shares.

Used by System III (constraint_signal.py), its look-ahead filters (lookahead.py, safety_layer.py) and the
Stable-Baselines3 reward wrapper (sb3.py); it imports nothing of the algorithms.
"""

from __future__ import annotations

from typing import TypeVar

import gymnasium as gym
import torch
from torch import nn

from s3formal.rl.nets import action_dim, mlp

__all__ = ["ForwardModel", "merge_moments"]

M = TypeVar("M", float, torch.Tensor)


def merge_moments(n: M, mean: M, m2: M, b: M | float, b_mean: M, b_m2: M) -> tuple[M, M, M]:
    """Chan et al.'s parallel merge of two samples' count, mean and sum of squared deviations ``M2``: the
    running ``(n, mean, m2)`` and a batch's ``(b, b_mean, b_m2)`` give the union's ``(n + b, mean, m2)``.
    Floats or tensors alike (the observation normaliser, the model's delta statistics, System III's cost
    scale)."""
    total = n + b
    diff = b_mean - mean
    return total, mean + diff * b / total, m2 + b_m2 + diff * diff * n * b / total  # type: ignore[return-value]


class ForwardModel(nn.Module):
    """``f(s, a) = s_raw + mu_D + sigma_D * g(s_norm, enc(a))``, ``mu_D`` / ``sigma_D`` the running mean and
    standard deviation of the observed deltas ``s' - s`` per dimension (:meth:`update_stats`).

    The net predicts the *standardised* delta and :meth:`loss` is the squared error in those units, so every
    observation dimension counts alike. With the raw MSE a world's position (moving about 0.003 per step)
    weighs nothing against its 70-odd lidar dimensions: on PointGoal1 the raw-MSE model's one-step position
    error was 0.016, five times the step itself, and a spec scored on its predictions saw noise."""

    delta_mean: torch.Tensor
    delta_std: torch.Tensor
    delta_m2: torch.Tensor
    delta_count: torch.Tensor

    def __init__(self, obs_dim: int, action_space: gym.Space, hidden: tuple[int, ...]) -> None:
        super().__init__()
        self.action_space = action_space
        self.net = mlp([obs_dim + action_dim(action_space), *hidden, obs_dim], out_gain=1.0, act=nn.ReLU)
        self.register_buffer("delta_mean", torch.zeros(obs_dim))
        self.register_buffer("delta_std", torch.ones(obs_dim))
        self.register_buffer("delta_m2", torch.zeros(obs_dim, dtype=torch.float64))
        self.register_buffer("delta_count", torch.zeros((), dtype=torch.float64))
        self.low: torch.Tensor | None = None  # Box actions are clipped to the bounds, as the env clips them
        self.high: torch.Tensor | None = None
        if isinstance(action_space, gym.spaces.Box):
            self.low = torch.as_tensor(action_space.low, dtype=torch.float32).reshape(-1)
            self.high = torch.as_tensor(action_space.high, dtype=torch.float32).reshape(-1)

    def inputs(self, norm: torch.Tensor, enc_actions: torch.Tensor) -> torch.Tensor:
        """The net's input ``[norm(s), enc(a)]``, ``Box`` actions clipped to the bounds (as the env does)."""
        if self.low is not None and self.high is not None:
            enc_actions = torch.clamp(enc_actions, self.low, self.high)
        return torch.cat([norm, enc_actions], dim=-1)

    def g(self, x: torch.Tensor, detach: bool = False, width: int | None = None) -> torch.Tensor:
        """The standardised delta ``g(x)`` of the net's input ``x`` (:meth:`inputs`), layer by layer as
        functions (no module-call overhead per layer); ``detach``: on detached weights, so gradients reach
        ``x`` (the actions) but never the model's parameters; ``width``: only the first ``width`` output
        dimensions (the last layer's first rows: the same values)."""
        last = len(self.net) - 1
        for i, layer in enumerate(self.net):
            if isinstance(layer, nn.Linear):
                w, b = (layer.weight.detach(), layer.bias.detach()) if detach else (layer.weight, layer.bias)
                if i == last and width is not None:
                    w, b = w[:width], b[:width]
                x = nn.functional.linear(x, w, b)
            elif isinstance(layer, nn.ReLU):
                x = torch.relu(x)
            else:
                x = layer(x)
        return x

    def forward(self, raw: torch.Tensor, norm: torch.Tensor, enc_actions: torch.Tensor) -> torch.Tensor:
        return self.predict(raw + self.delta_mean, self.inputs(norm, enc_actions))

    def frozen(self, raw: torch.Tensor, norm: torch.Tensor, enc_actions: torch.Tensor) -> torch.Tensor:
        """``forward`` with the weights detached: gradients reach the inputs (the actions), never the
        model's parameters. The same function as ``forward``, layer by layer, without the cost of
        ``torch.func.functional_call``'s parameter swap (about a third of the constraint term's time)."""
        return self.predict(raw + self.delta_mean, self.inputs(norm, enc_actions), detach=True)

    def predict(self, base: torch.Tensor, x: torch.Tensor, detach: bool = False) -> torch.Tensor:
        """``base + sigma_D * g(x)`` with ``base = s + mu_D`` (the prediction's part that needs no net); a
        ``base`` narrower than the observation gives the prediction's first ``base.shape[1]`` dimensions."""
        w = base.shape[-1]
        if w == self.delta_std.shape[0]:
            return torch.addcmul(base, self.delta_std, self.g(x, detach))
        return torch.addcmul(base, self.delta_std[:w], self.g(x, detach, w))

    def loss(
        self, raw: torch.Tensor, norm: torch.Tensor, enc_actions: torch.Tensor, real_next: torch.Tensor
    ) -> torch.Tensor:
        """``L_model``: the mean over the batch of ``||g(s, a) - (s' - s - mu_D) / sigma_D||^2``."""
        return self.loss_on_inputs(self.inputs(norm, enc_actions), self.target(raw, real_next))

    def target(self, raw: torch.Tensor, real_next: torch.Tensor) -> torch.Tensor:
        """The standardised delta ``(s' - s - mu_D) / sigma_D`` that ``g`` learns."""
        return (real_next - raw - self.delta_mean) / self.delta_std

    def loss_on_inputs(self, x: torch.Tensor, target: torch.Tensor, weight: float = 1.0) -> torch.Tensor:
        """``weight`` times the batch mean of ``||g(x) - target||^2`` (the sum over the batch and the
        dimensions, times ``weight / B``: two ops, as every minibatch of System III needs it)."""
        return nn.functional.mse_loss(self.g(x), target, reduction="sum") * (weight / x.shape[0])

    @torch.no_grad()
    def update_stats(self, deltas: torch.Tensor) -> None:
        """Merge a batch ``(B, D)`` of observed deltas into the running mean and variance (Chan et al.)."""
        x = deltas.detach().to(torch.float64).reshape(-1, self.delta_mean.shape[0])
        if x.shape[0] == 0:
            return
        b = float(x.shape[0])
        b_mean, b_m2 = x.mean(0), x.var(0, unbiased=False) * b
        n, mean = self.delta_count, self.delta_mean.double()
        total, mean, m2 = merge_moments(n, mean, self.delta_m2, b, b_mean, b_m2)
        self.delta_m2.copy_(m2)
        self.delta_mean.copy_(mean)
        self.delta_count.copy_(total)
        self.delta_std.copy_((m2 / total).sqrt().clamp_min(1e-6))  # a constant dimension: its delta is mu_D
