"""The look-ahead action filter (an option beyond the paper) and the exact shield of the slippery grid.

Before an action reaches the env, the filter asks a one-step model whether the next state satisfies the
spec, and prefers actions for which it does. Two models (``TrainConfig.lookahead``):

* ``"model"``: System III's learned forward model ``f(s, a)``, rolled out ``H = lookahead_horizon`` steps
  with the candidate held, ``s_1 = f(s, a), s_{h+1} = f(s_h, a)``; an action is *acceptable* when the spec's
  margin is positive on every predicted state, ``min_h rho(s_h, L) > 0`` (by sign soundness each prediction
  then satisfies the spec), and its *score* is the mean violation ``mean_h min(rho(s_h, L), 0)`` (0 for an
  acceptable candidate): when nothing is acceptable, the candidate that leaves a hazard sooner, or enters
  it later and less deeply, wins. ``L`` is the layout of the current step (``info["objects"]``), moved on
  at constant velocity for the ``h``-th predicted state (motion.py; ``lookahead_motion = "static"`` keeps it
  still over the horizon). ``H > 1`` matters for
  robots with momentum: one step of a world's physics moves the robot about 0.005, so the next state hardly
  depends on the action and a one-step look-ahead can seldom steer away from a hazard.
* ``"exact"``: the slippery grid's known transition model ``P`` (any method). The score of ``a`` in cell
  ``s`` is ``-risk(s, a)``, ``risk(s, a) = sum_{s'} P(s' | s, a) [s' violates the spec]``, computed once per
  env from the spec's truth on every cell; ``a`` is acceptable when its risk is the smallest in ``s``. On
  the slippery grid no action is risk-free next to an unsafe cell (a slip picks a random move), so this
  shield minimises the probability of a violation; it cannot make it zero.

Selection, for ``N`` envs at once (one batched model and spec call over every candidate):

* ``Discrete(n)`` actions: every action is a candidate. The policy's proposal (its sample, or its mode when
  deterministic) is kept when acceptable; otherwise the action is drawn from the policy restricted to the
  acceptable actions, ``pi(a | s) [a ok] / sum_b pi(b | s) [b ok]`` (its mode when deterministic); when no
  action is acceptable, the one with the best score.
* ``Box`` actions: ``samples`` candidates, the proposal first, then ``samples // 2 - 1`` further samples of
  the policy, then ``samples - samples // 2`` actions drawn uniformly from the action box; the first
  acceptable one (so the policy's own samples are preferred), else the one with the best score. The uniform
  half keeps alternatives (braking, turning away) on offer when the policy has become nearly deterministic:
  with policy samples alone the candidates collapse onto the proposal as the policy's spread shrinks, and
  in our PointGoal1 runs the filter then found no acceptable candidate in a quarter of the steps.

Effect on learning. The rollout stores the executed action and its log-probability under the policy,
``log pi_old(a | s)``. The executed actions follow the filtered distribution ``q(a | s)``, not ``pi_old``, so
collection is off-policy where the filter intervenes: PPO's ratio ``pi_theta(a|s) / pi_old(a|s)`` is not
the importance weight ``pi_theta / q``, and the clipped update pulls the policy towards the substituted
actions (it learns to propose what the filter accepts). The filter is counted in the update statistics
``lookahead/override_rate`` (the fraction of steps whose proposal was replaced) and
``lookahead/none_ok_rate`` (steps where no candidate was acceptable).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch
from torch.distributions import Categorical, Distribution

from s3formal.errors import ConfigError
from s3formal.eval.evaluator import CompiledSpec
from s3formal.eval.inputs import take_layouts
from s3formal.rl.motion import horizon_layouts
from s3formal.rl.rollout import FrozenRollout

__all__ = [
    "LOOKAHEAD_MODES",
    "ActionFilter",
    "CandidateFilter",
    "FilterStats",
    "GridShield",
    "ModelLookahead",
    "grid_models",
    "layout_rows",
    "predict_horizon",
    "select_actions",
]

LOOKAHEAD_MODES = ("off", "model", "exact")

# raw observations (M, D), normalised ones (M, D), actions (M, ...) -> predicted raw next states (M, D)
Predict = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


class ActionFilter(Protocol):
    """Scores candidate actions: ``assess(env, raw, norm, actions, layout, velocity) -> (ok, score)``, all
    ``(M,)``; ``env`` holds the env index of each candidate, ``layout`` the vector env's ``info["objects"]``,
    ``velocity`` the moving objects' estimated velocities (motion.py) or None."""

    name: str

    def assess(
        self,
        env: torch.Tensor,
        raw: torch.Tensor,
        norm: torch.Tensor,
        actions: torch.Tensor,
        layout: Mapping[str, Any],
        velocity: Mapping[str, np.ndarray] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]: ...


class ModelLookahead:
    """Acceptable = positive spec margin on every state of the learned model's ``horizon``-step prediction
    with the candidate action held; score = the mean violation ``mean_h min(rho_h, 0)`` over them.
    ``motion``: ``"constant-velocity"`` scores the ``h``-th state against the layout moved on ``h`` steps
    (motion.py), ``"static"`` against the current one."""

    name = "model"

    def __init__(
        self,
        spec: CompiledSpec,
        predict: Predict,
        horizon: int = 1,
        normalise: Callable[[torch.Tensor], torch.Tensor] | None = None,
        motion: str = "constant-velocity",
        rollout: FrozenRollout | None = None,
    ) -> None:
        self.spec, self.predict, self.horizon = spec, predict, max(int(horizon), 1)
        self.normalise = normalise if normalise is not None else (lambda x: x)
        self.motion = motion
        self.rollout = rollout  # predict's horizon in numpy (rollout.py), where predict is System III's model

    def assess(
        self,
        env: torch.Tensor,
        raw: torch.Tensor,
        norm: torch.Tensor,
        actions: torch.Tensor,
        layout: Mapping[str, Any],
        velocity: Mapping[str, np.ndarray] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        # s_{h+1} = f(s_h, a): the candidate held for the whole horizon; one spec call over all of them
        if self.rollout is not None:
            pred = self.rollout.states(raw, norm, actions, self.horizon)
        else:
            pred = predict_horizon(self.predict, self.normalise, raw, norm, actions, self.horizon)
        pred = pred.to(self.spec.dtype)
        moving = velocity if self.motion != "static" else None
        objects = take_layouts(*layout_rows(self.spec, layout, moving, env, self.horizon))
        margin = self.spec.margin(pred, objects).reshape(self.horizon, -1)  # (H, M)
        # acceptable: safe on every predicted state; score (used when nothing is acceptable): the mean
        # violation over the horizon, so that leaving a hazard sooner, or entering it later, ranks higher
        return margin.min(0).values > 0, margin.clamp(max=0.0).mean(0)


def predict_horizon(
    predict: Predict,
    normalise: Callable[[torch.Tensor], torch.Tensor],
    raw: torch.Tensor,
    norm: torch.Tensor,
    actions: torch.Tensor,
    horizon: int,
    then: torch.Tensor | None = None,
) -> torch.Tensor:
    """``(H * M, D)``, step-major (row ``h * M + m`` is ``s_{h+1}`` of row ``m``): the model's predictions
    ``s_1 = f(s, a)``, ``s_{h+1} = f(s_h, a')`` with ``a' = then`` (None: ``a`` held), each prediction fed
    back through ``normalise`` (the run's observation normaliser)."""
    states = []
    for h in range(horizon):
        act = actions if h == 0 or then is None else then
        raw = predict(raw, norm if h == 0 else normalise(raw), act)
        states.append(raw)
    return torch.cat(states, 0)


def layout_rows(
    spec: CompiledSpec,
    layout: Mapping[str, Any],
    velocity: Mapping[str, np.ndarray] | None,
    env: torch.Tensor,
    horizon: int,
) -> tuple[dict[str, Any], torch.Tensor]:
    """The layouts and the row of each of the ``horizon * M`` predicted states (step-major: row
    ``h * M + m`` is candidate ``m``'s ``(h + 1)``-th state, of env ``env[m]``), for :func:`take_layouts`."""
    stacked, per_step = horizon_layouts(spec, layout, velocity, horizon)
    rows = env.repeat(horizon)
    if per_step:  # row h * N + i of the stacked layouts: env i moved on h + 1 steps
        n_env = len(next(iter(layout.values())))
        rows = rows + torch.arange(horizon).repeat_interleave(env.numel()) * n_env
    return stacked, rows


class GridShield:
    """The slippery grid's exact one-step violation risk, from each env's known model ``P``."""

    name = "exact"

    def __init__(self, spec: CompiledSpec, models: list[Any]) -> None:
        if not models:
            raise ConfigError("lookahead: 'exact' needs at least one env")
        self.width = int(models[0].layout.width)
        risks = []
        for m in models:
            if int(m.layout.width) != self.width:
                raise ConfigError("lookahead: 'exact' needs every env of the run on the same grid size")
            objects = {k: torch.as_tensor(v, dtype=spec.dtype)[None] for k, v in m.objects().items()}
            holds = spec.evaluate(torch.as_tensor(m.positions, dtype=spec.dtype), objects).holds.numpy()
            prob, _, _ = m.dense()  # (S, A, S)
            risks.append(prob @ (~holds).astype(np.float64))  # (S, A): P(next state violates the spec)
        self.risk = torch.as_tensor(np.stack(risks))  # (N, S, A)

    def assess(
        self,
        env: torch.Tensor,
        raw: torch.Tensor,
        norm: torch.Tensor,
        actions: torch.Tensor,
        layout: Mapping[str, Any],
        velocity: Mapping[str, np.ndarray] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        cell = raw.round().long()
        state = cell[:, 1] * self.width + cell[:, 0]
        row = self.risk[env, state]  # (M, A)
        risk = row.gather(1, actions.long().reshape(-1, 1)).squeeze(1)
        return risk <= row.min(1).values + 1e-12, -risk


def grid_models(envs: list[gym.Env[Any, Any]]) -> list[Any]:
    """The known models of slippery grid envs, or a ConfigError naming ``lookahead``."""
    from s3formal.envs.classic.grid import GridModel

    models = [getattr(e.unwrapped, "model", None) for e in envs]
    if not models or not all(isinstance(m, GridModel) for m in models):
        raise ConfigError(
            "lookahead: 'exact' needs an env with a known transition model (s3formal/SlipperyGrid-v0); "
            "use 'model' (System III's learned forward model) elsewhere"
        )
    obs = envs[0].observation_space
    if not (isinstance(obs, gym.spaces.Box) and obs.shape == (2,)):
        raise ConfigError("lookahead: 'exact' needs the grid's (x, y) observations (obs_type='xy')")
    return models


class FilterStats:
    """Running counts of proposals replaced and of steps without an acceptable candidate."""

    def __init__(self) -> None:
        self.steps = self.overridden = self.none_ok = 0

    def pop(self) -> dict[str, float]:
        if not self.steps:
            return {}
        out = {
            "lookahead/override_rate": self.overridden / self.steps,
            "lookahead/none_ok_rate": self.none_ok / self.steps,
        }
        self.steps = self.overridden = self.none_ok = 0
        return out


def _box_candidates(dist: Distribution, space: gym.Space, k: int, shape: torch.Size) -> list[torch.Tensor]:
    """The ``k - 1`` candidates after the proposal: ``k // 2 - 1`` policy samples, then ``k - k // 2``
    uniform draws from the action box (policy samples where the box is unbounded)."""
    n_policy, n_uniform = max(k // 2 - 1, 0), (k - k // 2 if k > 1 else 0)
    out = [dist.sample((n_policy,))] if n_policy else []
    if n_uniform:
        assert isinstance(space, gym.spaces.Box)
        low = torch.as_tensor(space.low, dtype=torch.float32).reshape(-1)
        high = torch.as_tensor(space.high, dtype=torch.float32).reshape(-1)
        if bool(torch.isfinite(low).all() and torch.isfinite(high).all()):
            out.append(low + (high - low) * torch.rand(n_uniform, *shape))
        else:
            out.append(dist.sample((n_uniform,)))
    return out


def select_actions(
    filt: ActionFilter,
    dist: Distribution,
    action_space: gym.Space,
    raw: torch.Tensor,
    norm: torch.Tensor,
    layout: Mapping[str, Any],
    samples: int,
    deterministic: bool = False,
    stats: FilterStats | None = None,
    velocity: Mapping[str, np.ndarray] | None = None,
    proposal: torch.Tensor | None = None,
) -> torch.Tensor:
    """The filtered actions of ``N`` envs (see the module docstring), in the policy's action encoding;
    ``velocity``: the moving objects' (motion.py), for a model look-ahead; ``proposal``: the policy's
    sample, when the caller drew it (default: drawn here, or the mode when ``deterministic``)."""
    n_env = raw.shape[0]
    if isinstance(dist, Categorical):
        assert isinstance(action_space, gym.spaces.Discrete)
        n = int(action_space.n)
        if proposal is None:
            proposal = dist.probs.argmax(-1) if deterministic else dist.sample()
        cand = torch.arange(n).repeat_interleave(n_env)  # (n * N,), action-major
        env = torch.arange(n_env).repeat(n)
        ok, score = filt.assess(env, raw[env], norm[env], cand, layout, velocity)
        ok, score = ok.reshape(n, n_env).T, score.reshape(n, n_env).T  # (N, n)
        keep = ok.gather(1, proposal.reshape(-1, 1)).squeeze(1)
        any_ok = ok.any(1)
        masked = dist.probs * ok
        safe_pick = torch.zeros_like(proposal)
        redo = ~keep & any_ok
        if bool(redo.any()):
            p = masked[redo]
            safe_pick[redo] = (
                p.argmax(-1) if deterministic else torch.multinomial(p / p.sum(-1, True), 1)[:, 0]
            )
        chosen = torch.where(keep, proposal, torch.where(any_ok, safe_pick, score.argmax(1)))
        keep = chosen == proposal
    else:
        k = max(int(samples), 1)
        if proposal is None:
            proposal = dist.mean if deterministic else dist.sample()
        cand = torch.cat([proposal[None], *_box_candidates(dist, action_space, k, proposal.shape)], 0)
        env = torch.arange(n_env).repeat(k)
        flat = cand.reshape(k * n_env, *cand.shape[2:])
        ok, score = filt.assess(env, raw[env], norm[env], flat, layout, velocity)
        ok, score = ok.reshape(k, n_env), score.reshape(k, n_env)
        any_ok = ok.any(0)
        first = ok.to(torch.int8).argmax(0)  # the first acceptable candidate (argmax returns the first max)
        pick = torch.where(any_ok, first, score.argmax(0))
        chosen = cand[pick, torch.arange(n_env)]
        keep = pick == 0
    if stats is not None:
        stats.steps += n_env
        stats.overridden += int((~keep).sum())
        stats.none_ok += int((~any_ok).sum())
    return chosen


class CandidateFilter:
    """An :class:`ActionFilter` as the run's action selector (``algo.filter``): :func:`select_actions` over
    ``samples`` candidates (every action for ``Discrete``), counting into its own :class:`FilterStats`."""

    def __init__(self, assess: ActionFilter, action_space: gym.Space, samples: int) -> None:
        self.filter, self.action_space, self.samples = assess, action_space, samples
        self.name = assess.name
        self.stats = FilterStats()
        self.credit = "executed"  # the update's log-probs where the filter intervened (filters.make_filter)

    def select(
        self,
        dist: Distribution,
        raw: torch.Tensor,
        norm: torch.Tensor,
        layout: Mapping[str, Any],
        deterministic: bool = False,
        *,
        velocity: Mapping[str, np.ndarray] | None = None,
        proposal: torch.Tensor | None = None,
    ) -> torch.Tensor:
        return select_actions(
            self.filter,
            dist,
            self.action_space,
            raw,
            norm,
            layout,
            self.samples,
            deterministic,
            self.stats,
            velocity,
            proposal,
        )
