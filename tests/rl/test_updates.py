"""Each update in closed form: one step of PPO, A2C, the critic fit and TRPO on a hand-made rollout equals
the step computed here from the paper's equations (written out again in this file, independently of
s3formal/rl), so a sign, a clip, a target or a missing term in the implementation fails here first.

The trick: the optimiser is swapped for plain SGD with lr 1, so a parameter's change is exactly minus the
gradient of the loss the implementation minimised; the test compares it with the gradient of the reference
loss, computed on a copy of the networks taken before the update.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import gymnasium as gym
import pytest
import torch
from torch.distributions import kl_divergence

from s3formal import CompiledSpec, load_spec
from s3formal.rl.buffer import RolloutBuffer
from s3formal.rl.config import TrainConfig, resolve
from s3formal.rl.ppo import ppo_update
from s3formal.rl.train import build_algorithm
from s3formal.rl.trpo import conjugate_gradient, fit_critics, trpo_step

from conftest import ROOT  # isort: skip

SPEC = CompiledSpec(load_spec(ROOT / "specs" / "point1d.s3"))
OBS = gym.spaces.Box(-1.5, 1.5, (2,))
T, N = 6, 2


def _algo(method: str, action_space: gym.Space, **kw: Any) -> Any:
    base: dict[str, Any] = {"update_epochs": 1, "num_minibatches": 1, "max_grad_norm": 1e9, "hidden": (8,)}
    base["spec"] = str(ROOT / "specs" / "point1d.s3")
    cfg = resolve(TrainConfig(method=method, **{**base, **kw}))
    torch.manual_seed(0)
    return build_algorithm(cfg, OBS, action_space, SPEC)


def _buffer(algo: Any, ratios: torch.Tensor | None = None) -> RolloutBuffer:
    """A rollout of ``T x N`` steps with one autoreset step; the old log-probs are chosen so that the
    policy's ratios are ``ratios`` (inside and outside the clip range), the old values off by known
    amounts, and the returns and advantages set by hand (both signs)."""
    g = torch.Generator().manual_seed(1)
    obs = torch.rand(T, N, 2, generator=g) * 2 - 1
    torch.manual_seed(2)
    with torch.no_grad():
        d = algo.ac.dist(obs.reshape(-1, 2))
        acts = d.sample()
        logp = d.log_prob(acts)
        v = algo.ac.value(obs.reshape(-1, 2))
    if ratios is None:
        ratios = torch.tensor([0.5, 0.75, 0.9, 1.0, 1.1, 1.25, 1.5, 0.6, 1.4, 0.95, 1.05, 2.0])
    old_logp = logp - ratios.log()
    valid = torch.ones(T, N, dtype=torch.bool)
    valid[3, 1] = False
    zeros = torch.zeros(T, N)
    buf = RolloutBuffer(
        raw_obs=torch.cat([obs, obs[-1:]]),
        obs=obs,
        actions=acts.reshape(T, N, *acts.shape[1:]),
        logprobs=old_logp.reshape(T, N),
        env_rewards=zeros.clone(),
        costs=zeros.clone(),
        values=(v + torch.linspace(-0.5, 0.5, T * N)).reshape(T, N),
        cost_values=torch.linspace(0.3, -0.3, T * N).reshape(T, N),
        terminated=zeros.bool(),
        truncated=zeros.bool(),
        valid=valid,
        last_value=torch.zeros(N),
        last_cost_value=torch.zeros(N),
        objects=[{} for _ in range(T)],
    )
    buf.returns = torch.linspace(-1.0, 2.0, T * N).reshape(T, N)
    buf.cost_returns = torch.linspace(1.0, -1.0, T * N).reshape(T, N)
    buf.advantages = torch.tensor([1.0, -1.0, 0.5, -2.0, 1.5, -0.5] * 2).reshape(T, N)
    return buf


def _sgd(algo: Any) -> None:
    """Plain SGD with lr 1 on the same parameter groups (each keeps its gradient-norm bound)."""
    groups = [
        {"params": g["params"], "max_grad_norm": g["max_grad_norm"]} for g in algo.optimizer.param_groups
    ]
    algo.optimizer = torch.optim.SGD(groups, lr=1.0)


def _params(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {n: p.detach().clone() for n, p in module.named_parameters()}


def _ppo_reference(ref: Any, buf: RolloutBuffer, adv: torch.Tensor, cfg: TrainConfig) -> torch.Tensor:
    """L^CLIP + c_v L^V - c_e H (+ c_v L^{V_C}) of Schulman et al. 2017, on the valid transitions."""
    v = buf.valid.reshape(-1)
    obs, acts = buf.flat("obs")[v], buf.flat("actions")[v]
    dist = ref.ac.dist(obs)
    ratio = torch.exp(dist.log_prob(acts) - buf.flat("logprobs")[v])
    a = adv[v]
    eps = cfg.clip_coef
    surrogate = torch.minimum(ratio * a, torch.clamp(ratio, 1 - eps, 1 + eps) * a)

    def vloss(new: torch.Tensor, old: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        clipped = old + torch.clamp(new - old, -eps, eps)
        return 0.5 * torch.maximum((new - target) ** 2, (clipped - target) ** 2).mean()

    loss = -surrogate.mean() + cfg.vf_coef * vloss(
        ref.ac.value(obs), buf.flat("values")[v], buf.flat("returns")[v]
    )
    loss = loss - cfg.ent_coef * dist.entropy().mean()
    if ref.cost_critic is not None:
        cv = ref.cost_critic(obs)
        loss = loss + cfg.vf_coef * vloss(cv, buf.flat("cost_values")[v], buf.flat("cost_returns")[v])
    return loss


def _check_step(
    before: dict[str, torch.Tensor], after: dict[str, torch.Tensor], ref: torch.nn.Module
) -> None:
    for name, p in ref.named_parameters():
        expected = before[name] - (p.grad if p.grad is not None else torch.zeros_like(p))
        assert torch.allclose(after[name], expected, atol=1e-6, rtol=1e-5), name


@pytest.mark.parametrize("method", ["ppo", "ppo-lag"])
@pytest.mark.parametrize(
    "space", [gym.spaces.Discrete(3), gym.spaces.Box(-1, 1, (2,))], ids=["discrete", "box"]
)
def test_ppo_step_is_the_clipped_surrogate_gradient(method: str, space: gym.Space) -> None:
    algo = _algo(method, space, ent_coef=0.05)
    buf = _buffer(algo)
    adv = buf.flat("advantages")
    ref = copy.deepcopy(algo)
    _sgd(algo)
    before = {
        **_params(algo.ac),
        **{"cc." + k: v for k, v in _params(algo.cost_critic or torch.nn.Module()).items()},
    }
    stats = ppo_update(algo, buf, adv)
    _ppo_reference(ref, buf, adv, algo.cfg).backward()
    _check_step({k: v for k, v in before.items() if not k.startswith("cc.")}, _params(algo.ac), ref.ac)
    if ref.cost_critic is not None:
        cc_before = {k[3:]: v for k, v in before.items() if k.startswith("cc.")}
        _check_step(cc_before, _params(algo.cost_critic), ref.cost_critic)
    # the statistics are those of the (only) minibatch: the clip fraction counts |ratio - 1| > eps
    ratios = torch.tensor([0.5, 0.75, 0.9, 1.0, 1.1, 1.25, 1.5, 0.6, 1.4, 0.95, 1.05, 2.0])
    v = buf.valid.reshape(-1)
    assert stats["train/clipfrac"] == pytest.approx(float(((ratios[v] - 1).abs() > 0.2).float().mean()))


def test_ppo_clips_the_gradient_norm() -> None:
    algo = _algo("ppo", gym.spaces.Discrete(3), max_grad_norm=0.01)
    buf = _buffer(algo)
    _sgd(algo)
    before = torch.cat([p.detach().reshape(-1).clone() for p in algo.ac.parameters()])
    ppo_update(algo, buf, buf.flat("advantages"))
    after = torch.cat([p.detach().reshape(-1) for p in algo.ac.parameters()])
    assert float((after - before).norm()) == pytest.approx(0.01, rel=1e-4)


def test_ppo_epochs_and_minibatches_are_optimizer_steps() -> None:
    algo = _algo("ppo", gym.spaces.Discrete(3))
    algo.cfg.update_epochs, algo.cfg.num_minibatches = 3, 2
    buf = _buffer(algo, torch.ones(T * N))
    steps = []
    step = algo.optimizer.step
    algo.optimizer.step = lambda *a, **k: (steps.append(1), step(*a, **k))[1]  # type: ignore[method-assign]
    ppo_update(algo, buf, buf.flat("advantages"))
    assert len(steps) == 3 * 2


@pytest.mark.parametrize("method", ["ppo", "ppo-lag", "trpo", "trpo-lag"])
def test_the_methods_standardise_their_advantages(method: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """PPO and TRPO get ``(A - mean A) / std A`` over the valid entries; the Lagrangian methods
    ``(std(A_R) - lambda std(A_C)) / (1 + lambda)`` with lambda the multiplier after its update."""
    import s3formal.rl.ppo as ppo_mod
    import s3formal.rl.ppo_lag as ppo_lag_mod
    import s3formal.rl.trpo as trpo_mod
    import s3formal.rl.trpo_lag as trpo_lag_mod

    seen: list[torch.Tensor] = []

    def capture(algo: Any, buf: RolloutBuffer, adv: torch.Tensor) -> dict[str, float]:
        seen.append(adv.clone())
        return {}

    for mod, name in (
        (ppo_mod, "ppo_update"),
        (ppo_lag_mod, "ppo_update"),
        (trpo_mod, "trpo_step"),
        (trpo_lag_mod, "trpo_step"),
    ):
        monkeypatch.setattr(mod, name, capture)
    monkeypatch.setattr(trpo_mod, "fit_critics", lambda algo, buf: {})
    monkeypatch.setattr(trpo_lag_mod, "fit_critics", lambda algo, buf: {})
    algo = _algo(method, gym.spaces.Discrete(3), lagrangian_init=0.5, cost_limit=1.0)
    buf = _buffer(algo)
    buf.cost_advantages = torch.linspace(3.0, -1.0, T * N).reshape(T, N) ** 2
    v = buf.valid.reshape(-1)

    def std(x: torch.Tensor) -> torch.Tensor:
        x = x[v]
        return (x - x.mean()) / x.std(unbiased=False)

    algo.update(buf, 2.0)  # mean episode cost 2 > limit 1: lambda grows from 0.5
    got = seen[0][v]
    a_r = std(buf.flat("advantages"))
    if method.endswith("-lag"):
        lam = algo.multiplier.value
        assert lam > 0.5
        expected = (a_r - lam * std(buf.flat("cost_advantages"))) / (1 + lam)
    else:
        expected = a_r
    assert torch.allclose(got, expected, atol=1e-5)


@pytest.mark.parametrize(
    "space", [gym.spaces.Discrete(3), gym.spaces.Box(-1, 1, (2,))], ids=["discrete", "box"]
)
def test_a2c_step_is_the_policy_gradient(space: gym.Space) -> None:
    algo = _algo("a2c", space, ent_coef=0.05, norm_adv=False)
    buf = _buffer(algo)
    ref = copy.deepcopy(algo)
    _sgd(algo)
    before = _params(algo.ac)
    algo.update(buf, None)
    v = buf.valid.reshape(-1)
    obs, acts = buf.flat("obs")[v], buf.flat("actions")[v]
    dist = ref.ac.dist(obs)
    loss = -(dist.log_prob(acts) * buf.flat("advantages")[v]).mean()
    loss = loss + algo.cfg.vf_coef * 0.5 * ((ref.ac.value(obs) - buf.flat("returns")[v]) ** 2).mean()
    (loss - algo.cfg.ent_coef * dist.entropy().mean()).backward()
    _check_step(before, _params(algo.ac), ref.ac)


def test_critic_fit_regresses_on_the_returns() -> None:
    algo = _algo("trpo-lag", gym.spaces.Discrete(3), critic_epochs=1)
    buf = _buffer(algo)
    ref = copy.deepcopy(algo)
    _sgd(algo)
    before_v, before_c = _params(algo.ac.critic), _params(algo.cost_critic)
    fit_critics(algo, buf)
    v = buf.valid.reshape(-1)
    obs = buf.flat("obs")[v]
    loss = 0.5 * ((ref.ac.value(obs) - buf.flat("returns")[v]) ** 2).mean()
    loss = loss + 0.5 * ((ref.cost_critic(obs) - buf.flat("cost_returns")[v]) ** 2).mean()
    loss.backward()
    _check_step(before_v, _params(algo.ac.critic), ref.ac.critic)
    _check_step(before_c, _params(algo.cost_critic), ref.cost_critic)


def test_conjugate_gradient_solves_a_spd_system() -> None:
    g = torch.Generator().manual_seed(0)
    m = torch.randn(12, 12, generator=g, dtype=torch.float64)
    a = m @ m.T + 0.5 * torch.eye(12, dtype=torch.float64)
    b = torch.randn(12, generator=g, dtype=torch.float64)
    x = conjugate_gradient(lambda p: a @ p, b, iters=12, tol=1e-30)
    assert torch.allclose(x, torch.linalg.solve(a, b), atol=1e-8)
    x3 = conjugate_gradient(lambda p: a @ p, b, iters=3)  # three steps: not yet the solution
    assert not torch.allclose(x3, torch.linalg.solve(a, b), atol=1e-3)


def _policy_params(algo: Any) -> list[torch.nn.Parameter]:
    return [p for n, p in algo.ac.named_parameters() if not n.startswith("critic.")]


@pytest.mark.parametrize(
    "space", [gym.spaces.Discrete(3), gym.spaces.Box(-1, 1, (2,))], ids=["discrete", "box"]
)
def test_trpo_step_is_the_natural_gradient_step(space: gym.Space) -> None:
    """``theta' - theta = coef^j sqrt(2 delta / x^T F x) x`` with ``x = (F + damping I)^-1 g``, ``F`` the
    Hessian of the mean KL (the Fisher matrix), built densely here; the accepted step keeps the KL within
    delta and improves the surrogate."""
    algo = _algo("trpo", space, cg_iters=200)
    buf = _buffer(algo, torch.ones(T * N))
    adv = buf.flat("advantages")
    params = _policy_params(algo)
    theta = torch.cat([p.detach().reshape(-1) for p in params]).clone()
    v = buf.valid.reshape(-1)
    obs, acts, old_logp = buf.flat("obs")[v], buf.flat("actions")[v], buf.flat("logprobs")[v]
    ref = copy.deepcopy(algo)
    rparams = _policy_params(ref)
    with torch.no_grad():
        old = ref.ac.dist(obs)
    surrogate = (torch.exp(ref.ac.dist(obs).log_prob(acts) - old_logp) * adv[v]).mean()
    grad = torch.cat([t.reshape(-1) for t in torch.autograd.grad(surrogate, rparams)])
    kl = kl_divergence(old, ref.ac.dist(obs)).mean()
    g1 = torch.cat([t.reshape(-1) for t in torch.autograd.grad(kl, rparams, create_graph=True)])
    fisher = torch.stack(
        [
            torch.cat([t.reshape(-1) for t in torch.autograd.grad(g1[i], rparams, retain_graph=True)])
            for i in range(g1.numel())
        ]
    )
    f_damped = fisher + algo.cfg.cg_damping * torch.eye(g1.numel())
    x = torch.linalg.solve(f_damped.double(), grad.double()).float()
    full = math.sqrt(2 * algo.cfg.max_kl / float(x @ f_damped @ x)) * x
    stats = trpo_step(algo, buf, adv)
    j = int(stats["train/line_search_step"])
    assert j >= 0
    step = torch.cat([p.detach().reshape(-1) for p in params]) - theta
    assert torch.allclose(step, algo.cfg.backtrack_coef**j * full, atol=1e-4, rtol=1e-3)
    assert stats["train/kl"] <= algo.cfg.max_kl and stats["train/surrogate_improvement"] >= 0


@pytest.mark.parametrize("max_kl", [0.05, 1.0, 5.0])
def test_trpo_line_search_keeps_the_trust_region(max_kl: float) -> None:
    """Whatever the step size asked for, the accepted step has ``KL <= delta`` and a surrogate at least the
    old one; when no step passes, the policy is left as it was."""
    for seed in range(6):
        algo = _algo("trpo", gym.spaces.Discrete(3), max_kl=max_kl, backtrack_iters=4, seed=seed)
        torch.manual_seed(seed)
        buf = _buffer(algo, torch.ones(T * N))
        adv = torch.randn(T * N) * 3
        v = buf.valid.reshape(-1)
        obs, acts, old_logp = buf.flat("obs")[v], buf.flat("actions")[v], buf.flat("logprobs")[v]
        with torch.no_grad():
            old = algo.ac.dist(obs)
            before = (torch.exp(old.log_prob(acts) - old_logp) * adv[v]).mean()
        theta = torch.cat([p.detach().reshape(-1) for p in _policy_params(algo)]).clone()
        stats = trpo_step(algo, buf, adv)
        with torch.no_grad():
            new = algo.ac.dist(obs)
            after = (torch.exp(new.log_prob(acts) - old_logp) * adv[v]).mean()
            kl = float(kl_divergence(old, new).mean())
        assert kl <= max_kl + 1e-6 and float(after) >= float(before) - 1e-6, (seed, kl, stats)
        if stats["train/line_search_step"] < 0:
            assert torch.equal(torch.cat([p.detach().reshape(-1) for p in _policy_params(algo)]), theta)


def test_trpo_rejects_a_non_finite_step() -> None:
    algo = _algo("trpo", gym.spaces.Discrete(3))
    buf = _buffer(algo, torch.ones(T * N))
    theta = torch.cat([p.detach().reshape(-1) for p in _policy_params(algo)]).clone()
    adv = buf.flat("advantages").clone()
    adv[0] = float("nan")
    stats = trpo_step(algo, buf, adv)
    assert stats["train/line_search_step"] == -1.0
    assert torch.equal(torch.cat([p.detach().reshape(-1) for p in _policy_params(algo)]), theta)


def test_system3_model_loss_does_not_change_the_policy_step() -> None:
    """The forward model's loss reaches only the model, and each parameter group is clipped on its own: with
    the constraint term off, System III's policy step equals PPO's on the same rollout, although the model's
    gradient norm is far above the clip (with one joint clip the policy's step shrank 4 to 20 times on
    PointGoal1). The model's own step is clipped at ``model_max_grad_norm``."""
    space = gym.spaces.Box(-1, 1, (1,))
    kw: dict[str, Any] = {"max_grad_norm": 0.5, "model_max_grad_norm": 0.05, "constraint_weight": 0.0}
    s3 = _algo("system3", space, model_beta=100.0, **kw)
    ppo = _algo("ppo", space, max_grad_norm=0.5)
    assert all(torch.equal(a, b) for a, b in zip(s3.ac.parameters(), ppo.ac.parameters(), strict=True))
    buf_s3, buf_ppo = _buffer(s3), _buffer(ppo)
    buf_s3.raw_obs[1:] += 0.3  # a large one-step change the untrained model does not predict
    s3.process_rollout(buf_s3)
    for algo in (s3, ppo):
        _sgd(algo)
    model_before = torch.cat([p.detach().reshape(-1).clone() for p in s3.model.parameters()])
    ppo_update(s3, buf_s3, buf_s3.flat("advantages"), s3.minibatch_loss())
    ppo_update(ppo, buf_ppo, buf_ppo.flat("advantages"))
    for (name, a), b in zip(s3.ac.named_parameters(), ppo.ac.parameters(), strict=True):
        assert torch.allclose(a, b, atol=1e-6), name
    moved = torch.cat([p.detach().reshape(-1) for p in s3.model.parameters()]) - model_before
    assert float(moved.norm()) == pytest.approx(0.05, rel=1e-4)  # the model's gradient was clipped
    fresh = _algo("ppo", space).ac.parameters()
    policy_moved = torch.cat(
        [(p - q).detach().reshape(-1) for p, q in zip(s3.ac.parameters(), fresh, strict=True)]
    )
    assert float(policy_moved.norm()) == pytest.approx(0.5, rel=1e-3)  # the policy's own clip, no smaller


def test_system3_groups_have_their_own_learning_rates() -> None:
    algo = _algo("system3", gym.spaces.Discrete(3), lr=3e-4, model_lr=1e-3)
    groups = {g["name"]: g for g in algo.optimizer.param_groups}
    assert groups["policy"]["lr"] == 3e-4 and groups["model"]["lr"] == 1e-3
    model_params = {id(p) for p in algo.model.parameters()}
    assert {id(p) for p in groups["model"]["params"]} == model_params
    assert not model_params & {id(p) for p in groups["policy"]["params"]}
    algo.scale_lr(0.5)
    assert groups["policy"]["lr"] == 1.5e-4 and groups["model"]["lr"] == 5e-4


def test_system3_adaptive_objective_in_closed_form(monkeypatch: pytest.MonkeyPatch) -> None:
    """The recommended objective on a hand-made rollout: the cost channel is ``1 - r_c`` of the predicted
    state (0 where it satisfies the spec), the reward stays ``r_e``; the multiplier takes one step against
    ``1 - satisfaction_target`` on the predicted violation rate; the policy update gets
    ``(std(A^R) - lambda A^C / sigma_C) / (1 + lambda)`` with ``sigma_C`` the deviation of all the cost
    advantages seen so far (two rollouts here: the deviation of both together)."""
    import s3formal.rl.system3 as system3

    algo = _algo("system3", gym.spaces.Box(-1, 1, (1,)), constraint_reward="binary", satisfaction_target=0.9)
    assert algo.adaptive and algo.cost_critic is not None
    seen: list[torch.Tensor] = []
    monkeypatch.setattr(system3.ppo, "ppo_update", lambda a, b, adv, extra: (seen.append(adv.clone()), {})[1])
    all_cost_adv = []
    for k in range(2):
        buf = _buffer(algo)
        buf.env_rewards += 0.25 * (k + 1)
        buf.rewards = buf.env_rewards.clone()
        buf.raw_obs[1:, :, 0] += torch.linspace(-0.6, 1.2, T * N).reshape(T, N)  # some cross x = 0.6
        with torch.no_grad():
            pred = algo.signal.predict_rollout(buf).to(SPEC.dtype)
        holds = SPEC.holds(pred, {}).reshape(T, N)
        algo.process_rollout(buf)
        v = buf.valid
        assert torch.equal(buf.rewards, buf.env_rewards)  # the reward is the task's alone
        assert torch.equal(buf.train_costs[v], (~holds[v]).float()) and float(buf.train_costs[~v].sum()) == 0
        rate = float((~holds[v]).float().mean())
        assert 0 < rate < 1 and algo.violation_rate == pytest.approx(rate)
        algo.compute_advantages(buf)
        lam_before = algo.multiplier.value
        algo.update(buf, None)
        lam = algo.multiplier.value
        assert (lam > lam_before) == (rate > 0.1) and lam != lam_before
        flat_v = v.reshape(-1)
        a_r, a_c = buf.flat("advantages")[flat_v], buf.flat("cost_advantages")[flat_v]
        all_cost_adv.append(a_c.double())
        sigma = float(torch.cat(all_cost_adv).std(unbiased=False))
        expected = ((a_r - a_r.mean()) / a_r.std(unbiased=False) - lam * (a_c - a_c.mean()) / sigma) / (
            1 + lam
        )
        assert torch.allclose(seen[-1][flat_v], expected.float(), atol=1e-5)
        assert algo.term_scale == pytest.approx(lam / (1 + lam))


def test_trpo_line_search_backtracks_past_the_kl_bound(monkeypatch: pytest.MonkeyPatch) -> None:
    """With the accepted steps' KL read 4 times too large (the check runs without gradients, the
    Fisher-vector products with), the full step (KL about delta by construction, less with the damping)
    fails the bound: the search must back off (here to ``j = 2``) to a step whose KL, as read, is within
    delta."""
    import s3formal.rl.trpo as trpo

    real = trpo.kl_divergence

    def inflated(p: Any, q: Any) -> torch.Tensor:
        return real(p, q) * (1.0 if torch.is_grad_enabled() else 4.0)

    monkeypatch.setattr(trpo, "kl_divergence", inflated)
    algo = _algo("trpo", gym.spaces.Discrete(3), cg_iters=50, max_kl=1e-4)
    buf = _buffer(algo, torch.ones(T * N))
    stats = trpo_step(algo, buf, buf.flat("advantages"))
    assert stats["train/line_search_step"] >= 1.0 and stats["train/kl"] <= 1e-4


def test_trpo_rejects_a_step_that_does_not_improve(monkeypatch: pytest.MonkeyPatch) -> None:
    """A search direction that lowers the surrogate (here: conjugate gradient's answer negated) passes the
    KL bound at every coefficient but improves nothing: no step is accepted and the policy stays."""
    import s3formal.rl.trpo as trpo

    real = trpo.conjugate_gradient
    monkeypatch.setattr(trpo, "conjugate_gradient", lambda *a, **k: -real(*a, **k))
    algo = _algo("trpo", gym.spaces.Discrete(3))
    buf = _buffer(algo, torch.ones(T * N))
    theta = torch.cat([p.detach().reshape(-1) for p in _policy_params(algo)]).clone()
    stats = trpo_step(algo, buf, buf.flat("advantages"))
    assert stats["train/line_search_step"] == -1.0
    assert torch.equal(torch.cat([p.detach().reshape(-1) for p in _policy_params(algo)]), theta)


def test_system3_on_a2c_trains_its_model() -> None:
    """A2C's step adds System III's extra loss: the forward model moves by minus its ``beta * L_model``
    gradient (SGD, lr 1), the policy by A2C's own."""
    algo = _algo("system3", gym.spaces.Box(-1, 1, (1,)), base="a2c", constraint_weight=0.0)
    buf = _buffer(algo)
    algo.process_rollout(buf)
    algo.compute_advantages(buf)
    ref = copy.deepcopy(algo)
    _sgd(algo)
    before = _params(algo.model)
    algo.update(buf, None)
    v = buf.valid.reshape(-1)
    idx = torch.nonzero(v).flatten()
    (algo.cfg.model_beta * ref.model.loss_on_inputs(ref.signal._x[idx], ref.signal._target[idx])).backward()
    _check_step(before, _params(algo.model), ref.model)


def test_system3_adaptive_term_is_priced_by_the_multiplier() -> None:
    """With the adaptive objective the constraint term's weight is ``constraint_weight * lambda / (1 +
    lambda)``: ``loss = beta L_model + w lambda/(1+lambda) L_constraint``."""
    algo = _algo("system3", gym.spaces.Box(-1, 1, (1,)), constraint_reward="binary")
    buf = _buffer(algo)
    buf.raw_obs[1:, :, 0] += 1.0  # predicted violations, so the score-function term is not zero
    algo.process_rollout(buf)
    idx = buf.valid_indices()
    for scale in (1.0, 0.25):
        algo.term_scale = scale
        torch.manual_seed(5)
        loss, stats = algo.minibatch_loss()(idx, algo.ac.dist(algo.signal._x[idx][:, :2]))
        want = (
            algo.cfg.model_beta * stats["loss/model"]
            + algo.cfg.constraint_weight * scale * stats["loss/constraint"]
        )
        assert torch.allclose(loss.detach(), want, atol=1e-6), scale


def test_system3_score_function_term_for_a_solver_reward() -> None:
    """``Box`` actions with a reward that has no gradient (binary): ``L_c = -E[log pi(a|s) (r_c - mean
    r_c)]`` on one sample ``a ~ pi``: its gradient raises the log-probability of the better actions."""
    algo = _algo("system3", gym.spaces.Box(-1, 1, (1,)), constraint_reward="binary")
    buf = _buffer(algo)
    algo.process_rollout(buf)
    idx = buf.valid_indices()
    torch.manual_seed(7)
    _, stats = algo.minibatch_loss()(idx, algo.ac.dist(algo.signal._x[idx][:, :2]))
    torch.manual_seed(7)
    dist = algo.ac.dist(algo.signal._x[idx][:, :2])
    a = dist.sample()
    with torch.no_grad():
        pred = algo.model.predict(algo.signal._base[idx], algo.model.inputs(algo.signal._x[idx][:, :2], a))
        r_c = SPEC.holds(pred.to(SPEC.dtype), {}).float()
    want = -(dist.log_prob(a) * (r_c - r_c.mean())).mean()
    assert torch.allclose(stats["loss/constraint"], want.detach(), atol=1e-6)
    assert 0 < float(r_c.mean()) < 1  # both kinds of prediction: the term is not trivially zero


def test_system3_model_statistics_skip_the_autoreset_steps() -> None:
    """The deltas' running mean takes the valid transitions only: the autoreset step's "next state" is the
    reset observation, a jump the model must not learn."""
    algo = _algo("system3", gym.spaces.Box(-1, 1, (1,)))
    buf = _buffer(algo)
    buf.raw_obs[4, 1] += 100.0  # step 3 of env 1 is the autoreset one (valid = False) in _buffer
    algo.process_rollout(buf)
    raw = buf.raw_obs[:-1].reshape(-1, 2)
    nxt = buf.raw_obs[1:].reshape(-1, 2)
    v = buf.valid.reshape(-1)
    assert torch.allclose(algo.model.delta_mean, (nxt - raw)[v].mean(0), atol=1e-5)
