"""Running observation normalisation (the parallel mean/variance update of Chan et al., as in gymnasium's
``NormalizeObservation`` and CleanRL): ``norm(x) = clip((x - mean) / sqrt(var + eps), -clip, clip)``.

The statistics live in float64 tensors so that they are saved in checkpoints and restored exactly.
Safety specs are always evaluated on the *raw* observations; only the networks see normalised ones.
"""

from __future__ import annotations

import torch

from s3formal.rl.model import merge_moments

__all__ = ["RunningNorm"]


class RunningNorm:
    """Running mean and variance of ``(D,)`` vectors, updated with ``(B, D)`` batches."""

    def __init__(self, dim: int, clip: float = 10.0, eps: float = 1e-8, enabled: bool = True) -> None:
        self.mean = torch.zeros(dim, dtype=torch.float64)
        self.var = torch.ones(dim, dtype=torch.float64)
        self.count = torch.tensor(1e-4, dtype=torch.float64)
        self.clip, self.eps, self.enabled = clip, eps, enabled

    def update(self, x: torch.Tensor) -> None:
        if not self.enabled:
            return
        x = x.detach().to(torch.float64).reshape(-1, self.mean.shape[0])
        b_mean, b_var, b = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        m2 = self.var * self.count
        total, self.mean, m2 = merge_moments(self.count, self.mean, m2, b, b_mean, b_var * b)
        self.var = m2 / total
        self.count = total

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        if not self.enabled:
            return x
        out = (x.to(torch.float64) - self.mean) / torch.sqrt(self.var + self.eps)
        return out.clamp(-self.clip, self.clip).to(x.dtype)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"mean": self.mean.clone(), "var": self.var.clone(), "count": self.count.clone()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.mean, self.var, self.count = state["mean"].clone(), state["var"].clone(), state["count"].clone()
