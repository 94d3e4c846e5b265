"""System III's optional imitation of the filter's corrections (``correction_imitation``, system3.py step 5).

At the steps the filter corrected, the policy's proposal is pulled towards the executed action:

    L_imitate = E_t[ 1{corrected_t} * 1/2 || (a'_t - mu_theta(s_t)) / sg(sigma_theta(s_t)) ||^2 ]

for a diagonal Gaussian policy (the negative log-likelihood of ``a'_t`` up to its constant, with the deviation
held fixed so that the term moves the mean only and never widens the exploration), and
``-log pi_theta(a'_t | s_t)`` for a categorical one; the mean runs over all of the minibatch's rows, so the
term weighs as much as the corrections are frequent.
"""

from __future__ import annotations

import torch
from torch.distributions import Categorical, Distribution, Independent, Normal

from s3formal.rl.base import ExtraLoss

__all__ = ["CorrectionImitation", "imitation_loss"]


def imitation_loss(dist: Distribution, target: torch.Tensor, corrected: torch.Tensor) -> torch.Tensor:
    """``L_imitate`` of the rows of ``dist`` (the policy's distribution on a minibatch), ``target`` the
    executed actions of those rows and ``corrected`` their boolean mask."""
    if isinstance(dist, Categorical):
        nll = -dist.log_prob(target)
    else:
        base = dist.base_dist if isinstance(dist, Independent) else dist
        if not isinstance(base, Normal):
            raise TypeError(f"correction imitation needs a Gaussian or categorical policy, not {type(dist)}")
        z = (target.reshape(base.loc.shape) - base.loc) / base.scale.detach()
        nll = 0.5 * z.square().reshape(z.shape[0], -1).sum(-1)
    return (nll * corrected.to(nll.dtype)).mean()


class CorrectionImitation:
    """An :class:`~s3formal.rl.base.ExtraLoss` that adds ``kappa * L_imitate`` to another one's loss."""

    def __init__(
        self, inner: ExtraLoss, kappa: float, target: torch.Tensor, corrected: torch.Tensor
    ) -> None:
        self.inner, self.kappa = inner, kappa
        self.target, self.corrected = target, corrected  # (T * N, ...) and (T * N,), flat as the buffer

    def order(self, perm: torch.Tensor) -> None:
        self.inner.order(perm)

    def __call__(
        self, idx: torch.Tensor, dist: Distribution, rows: slice | None = None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        loss, stats = self.inner(idx, dist, rows)
        term = imitation_loss(dist, self.target[idx], self.corrected[idx])
        return loss + self.kappa * term, {**stats, "loss/imitation": term.detach()}
