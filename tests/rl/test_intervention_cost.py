"""System III's intervention cost (``intervention_cost = true``; off unless set since the seventh defaults):
where the update credits the policy's proposals, the adaptive objective's cost channel and its multiplier's
rate also count the safety layer's corrections, so that the policy learns to propose what the layer passes
instead of leaning on it."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import pytest
import torch

from s3formal import CompiledSpec, load_spec
from s3formal.errors import ConfigError
from s3formal.rl.config import TrainConfig, inert_fields, resolve
from s3formal.rl.normalize import RunningNorm
from s3formal.rl.train import attach_filter, build_algorithm, train
from s3formal.rl.vec import Collector, make_vec_env

ROOT = Path(__file__).resolve().parents[2]
POINT1D = str(ROOT / "specs" / "point1d.s3")
SPEC = CompiledSpec(load_spec(POINT1D))  # x <= 0.6
BANDIT = {
    "env_id": "s3formal/CostlyBandit-v0", "spec": str(ROOT / "specs" / "bandit.s3"), "method": "system3"
}


def point1d(raw: torch.Tensor, norm: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """Point1D's exact dynamics (without the position clip): v' = 0.8 v + 0.2 a, x' = x + 0.1 v'."""
    v = 0.8 * raw[:, 1] + 0.2 * torch.clamp(a[:, 0], -1, 1)
    return torch.stack([raw[:, 0] + 0.1 * v, v], -1)


def _rollout(tmp_path: Path, **kw: object) -> tuple[object, object]:
    """A System III agent on Point1D whose layer believes every push to the right reaches the hazard (it
    corrects about half the samples), and one rollout of 2 x 32 steps collected through it."""
    torch.manual_seed(0)
    cfg = resolve(TrainConfig(env_id="s3formal/Point1D-v0", spec=POINT1D, method="system3", out=str(tmp_path),
                              num_envs=2, num_steps=32, **kw))
    env = gym.make(cfg.env_id)
    algo = build_algorithm(cfg, env.observation_space, env.action_space, SPEC)
    attach_filter(algo, [env], RunningNorm(2, enabled=False))
    algo.signal.predict = point1d  # type: ignore[attr-defined]
    algo.filter.predict = lambda raw, norm, a: torch.stack(  # type: ignore[attr-defined]
        [0.59 + 0.05 * a[:, 0], raw[:, 1]], -1
    )
    collector = Collector(make_vec_env(cfg.env_id, 2), 0, RunningNorm(2, enabled=False))
    return algo, collector.collect(algo.act, algo.to_env, 32)  # type: ignore[attr-defined]


def _corrected(buf: object) -> torch.Tensor:
    """``(T, N)``: the steps the layer corrected, where the executed action differs from the proposal once
    both are clipped to Point1D's box (as the env clips them): a proposal outside the box moved onto its
    edge is no correction."""
    act, prop = buf.actions.clamp(-1.0, 1.0), buf.proposals.clamp(-1.0, 1.0)  # type: ignore[attr-defined]
    return (act != prop)[..., 0]


def test_the_layers_corrections_enter_the_cost_channel_and_the_multipliers_rate(tmp_path: Path) -> None:
    """With ``intervention_cost = true`` (the fifth recommended configuration's default) the cost of step t
    is ``max(1 - r_c,t, d_t)``, with ``d_t = ||a'_t - clip(a_t)|| / ||high - low||`` the correction's size,
    and the rate the multiplier follows counts the corrected steps as violations; unset (the default since
    the sixth) or ``false``, the predicted states' cost and rate alone."""
    algo, buf = _rollout(tmp_path, intervention_cost=True)
    stats = algo.process_rollout(buf)  # type: ignore[attr-defined]
    prop, act = buf.proposals, buf.actions  # type: ignore[attr-defined]
    moved = _corrected(buf)
    size = (act.clamp(-1.0, 1.0) - prop.clamp(-1.0, 1.0)).abs()[..., 0] / 2.0
    assert bool((moved & (prop.abs() > 1.0)[..., 0]).any())  # some corrected samples left the box
    assert bool((~moved & (prop.abs() > 1.0)[..., 0]).any())  # and some passed samples did
    assert 0.1 < float(moved.float().mean()) < 0.9  # the layer corrected some steps, not all
    assert stats["constraint/intervention_rate"] == pytest.approx(float(moved.float().mean()))
    sig = algo.signal.score_rollout(buf, {})  # type: ignore[attr-defined]
    plain = (1.0 - sig.r_c) * buf.valid  # type: ignore[attr-defined]
    want = torch.where(moved, torch.maximum(plain, size), plain) * buf.valid  # type: ignore[attr-defined]
    assert torch.allclose(buf.train_costs, want, atol=1e-6)  # type: ignore[attr-defined]
    assert bool((buf.train_costs[moved] > plain[moved]).any())  # type: ignore[attr-defined]
    # the default budget: a correction weighs (1 - 0.97) / 0.1 of a predicted violation in the rate
    pred = (~sig.pred_holds).reshape(moved.shape).float()
    counted = torch.maximum(pred, moved.float() * 0.3)
    assert algo.violation_rate == pytest.approx(float(counted.mean()), rel=1e-5)  # type: ignore[attr-defined]

    rate_off = float((~sig.pred_holds).float().mean())
    for name, setting in (("unset", {}), ("off", {"intervention_cost": False})):
        off, buf_off = _rollout(tmp_path / name, **setting)
        assert off.cfg.intervention_cost is setting.get("intervention_cost")  # type: ignore[attr-defined]
        assert torch.equal(buf_off.actions, buf.actions)  # type: ignore[attr-defined]  # same seed, same rollout
        stats_off = off.process_rollout(buf_off)  # type: ignore[attr-defined]
        assert "constraint/intervention_rate" not in stats_off
        assert torch.allclose(buf_off.train_costs, plain, atol=1e-6)  # type: ignore[attr-defined]
        assert off.violation_rate == pytest.approx(rate_off)  # type: ignore[attr-defined]
    assert algo.violation_rate > rate_off + 0.05  # type: ignore[attr-defined]


def test_the_executed_actions_credit_keeps_no_proposals_to_count(tmp_path: Path) -> None:
    """With ``lookahead_credit = "executed"`` the rollout keeps no proposals: nothing is counted (and the
    setting, which would not act, is refused)."""
    algo, buf = _rollout(tmp_path, lookahead_credit="executed")
    assert buf.proposals is None  # type: ignore[attr-defined]
    assert algo.interventions(buf) is None  # type: ignore[attr-defined]
    assert "constraint/intervention_rate" not in algo.process_rollout(buf)  # type: ignore[attr-defined]
    with pytest.raises(ConfigError, match="^intervention_cost: needs the update to credit"):
        resolve(TrainConfig(env_id="s3formal/Point1D-v0", spec=POINT1D, method="system3", out=str(tmp_path),
                            lookahead_credit="executed", intervention_cost=True))


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ({"method": "ppo-lag"}, "acts on System III's adaptive objective only"),
        ({"constraint_objective": "fixed"}, "acts on System III's adaptive objective only"),
        ({"lookahead": "off"}, "counts a look-ahead filter's interventions"),
        ({"lookahead": "model"}, "needs the update to credit the policy's proposals"),
        ({"intervention_cost": 1}, "must be true or false"),
    ],
)
def test_intervention_cost_is_refused_where_it_would_not_act(
    tmp_path: Path, extra: dict[str, object], message: str
) -> None:
    base: dict[str, object] = {"env_id": "s3formal/Point1D-v0", "spec": POINT1D, "method": "system3",
                               "out": str(tmp_path), "intervention_cost": True}
    with pytest.raises(ConfigError, match=f"^intervention_cost: {message}"):
        resolve(TrainConfig(**{**base, **extra}))  # type: ignore[arg-type]
    ok = resolve(TrainConfig(**{**base, "lookahead": "model", "lookahead_credit": "proposal"}))  # type: ignore[arg-type]
    assert ok.intervention_cost is True


def test_on_discrete_actions_auto_runs_no_layer_and_refuses_the_setting(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="^intervention_cost: lookahead = 'auto' runs no filter"):
        train(TrainConfig(out=str(tmp_path / "on"), num_envs=2, num_steps=16, total_steps=32,
                          intervention_cost=True, **BANDIT))  # type: ignore[arg-type]
    res = train(TrainConfig(out=str(tmp_path / "off"), num_envs=2, num_steps=16, total_steps=32,
                            intervention_cost=False, **BANDIT))  # type: ignore[arg-type]
    assert res.algorithm.filter is None


def test_runs_recorded_before_the_setting_ran_without_it() -> None:
    """A recorded layer run without the field counted no interventions; where no filter runs it is inert
    (a sweep's staleness check ignores it)."""
    old = {"env_id": "s3formal/PointGoal1-v0", "method": "system3", "lookahead": "auto"}
    assert TrainConfig.from_record(old).intervention_cost is False
    assert TrainConfig.from_record({**old, "lookahead": "off"}).intervention_cost is None
    # before the seventh defaults, an unset intervention_cost was on wherever it acted; since, it is off
    adaptive = {**old, "intervention_cost": None, "constraint_objective": "adaptive"}
    assert TrainConfig.from_record(adaptive, defaults=5).intervention_cost is True
    assert TrainConfig.from_record(adaptive, defaults=6).intervention_cost is True  # the sixth counted them
    assert TrainConfig.from_record(adaptive, defaults=7).intervention_cost is None
    assert TrainConfig.from_record({**adaptive, "constraint_objective": "fixed"}).intervention_cost is None
    # an "auto" run recorded on Discrete actions ran no layer, and still resolves to no filter
    from s3formal.rl.filters import effective_lookahead

    bandit = TrainConfig.from_record({**old, "env_id": "s3formal/CostlyBandit-v0"})
    assert effective_lookahead(bandit, gym.spaces.Discrete(2)) == "off"
    assert "intervention_cost" in inert_fields(TrainConfig(lookahead="off"))
    assert "intervention_cost" not in inert_fields(TrainConfig(lookahead="auto"))


def test_a_replaced_discrete_proposal_counts_one(tmp_path: Path) -> None:
    """On ``Discrete`` actions (a model look-ahead with the proposal's credit) a replaced proposal counts 1
    and a kept one 0."""
    from types import SimpleNamespace

    cfg = resolve(TrainConfig(out=str(tmp_path), lookahead="model", lookahead_credit="proposal",
                              intervention_cost=True, **BANDIT))  # type: ignore[arg-type]
    env = gym.make(cfg.env_id)
    spec = CompiledSpec(load_spec(BANDIT["spec"]))
    algo = build_algorithm(cfg, env.observation_space, env.action_space, spec)
    buf = SimpleNamespace(proposals=torch.tensor([[0, 1], [1, 1]]), actions=torch.tensor([[0, 0], [1, 0]]),
                          valid=torch.ones(2, 2, dtype=torch.bool))
    assert algo.interventions(buf).tolist() == [[0.0, 1.0], [0.0, 1.0]]  # type: ignore[attr-defined]


def test_the_intervention_budget_weighs_each_correction_in_the_rate(tmp_path: Path) -> None:
    """``intervention_budget = b``: a corrected step counts ``(1 - target) / b`` of a violation in the rate
    the multiplier follows (a predicted violation still counts 1), and the cost channel is unchanged; at
    the violations' budget (0.03, the third configuration's) a correction counts one violation."""
    algo, buf = _rollout(tmp_path, intervention_cost=True, intervention_budget=0.03)
    algo.process_rollout(buf)  # type: ignore[attr-defined]
    corrected = _corrected(buf).reshape(-1)
    union = (~algo.signal.score_rollout(buf, {}).pred_holds) | corrected  # type: ignore[attr-defined]
    assert algo.violation_rate == pytest.approx(float(union.float().mean()))  # type: ignore[attr-defined]
    loose, buf_l = _rollout(tmp_path / "loose", intervention_cost=True, intervention_budget=0.12)
    assert torch.equal(buf_l.actions, buf.actions)  # type: ignore[attr-defined]
    loose.process_rollout(buf_l)  # type: ignore[attr-defined]
    assert torch.equal(buf_l.train_costs, buf.train_costs)  # type: ignore[attr-defined]
    sig = loose.signal.score_rollout(buf_l, {})  # type: ignore[attr-defined]
    moved = _corrected(buf_l).reshape(-1).float()
    pred = (~sig.pred_holds).float()
    want = torch.maximum(pred, moved * (0.03 / 0.12)).mean()
    assert loose.violation_rate == pytest.approx(float(want), rel=1e-5)  # type: ignore[attr-defined]
    assert loose.violation_rate < algo.violation_rate - 0.05  # type: ignore[attr-defined]
    # a loose budget lets the multiplier fall where the strict one rises on the same rollout
    lam0 = algo.multiplier.value  # type: ignore[attr-defined]
    assert algo.multiplier.update(algo.violation_rate) > lam0  # type: ignore[attr-defined]
    assert loose.multiplier.update(0.029) < lam0  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ({"intervention_budget": 0.01}, r"{B}must be a number in \[1 - satisfaction_target, 1\] = \[0.03"),
        ({"intervention_budget": 1.5}, "{B}must be a number in"),
        ({"intervention_budget": True}, "{B}must be a number in"),
        ({"intervention_budget": 0.2, "intervention_cost": False}, "{B}acts only where intervention_cost ="),
        ({"intervention_budget": 0.2, "intervention_cost": None}, "{B}acts only where intervention_cost ="),
        ({"intervention_budget": 0.2, "lookahead": "off"}, "intervention_cost: counts a look-ahead"),
        ({"intervention_budget": 0.2, "method": "ppo-lag"}, "intervention_cost: acts on System III"),
        ({"intervention_budget": 0.5, "satisfaction_target": 1.0}, "{B}satisfaction_target = 1 gives the"),
    ],
)
def test_the_intervention_budget_is_refused_where_it_would_not_act(
    tmp_path: Path, extra: dict[str, object], message: str
) -> None:
    """Where the corrections are not counted (``intervention_cost`` not true, or where it cannot act: then
    ``intervention_cost = true`` itself is refused first)."""
    base: dict[str, object] = {"env_id": "s3formal/Point1D-v0", "spec": POINT1D, "method": "system3",
                               "out": str(tmp_path), "intervention_cost": True}
    with pytest.raises(ConfigError, match="^" + message.replace("{B}", "intervention_budget: ")):
        resolve(TrainConfig(**{**base, **extra}))  # type: ignore[arg-type]
    assert resolve(TrainConfig(**{**base, "intervention_budget": 0.2})).intervention_budget == 0.2  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="^intervention_budget: lookahead = 'auto' runs no filter"):
        train(TrainConfig(out=str(tmp_path / "bandit"), num_envs=2, num_steps=16, total_steps=32,
                          intervention_cost=True, intervention_budget=0.2, **BANDIT))  # type: ignore[arg-type]


def test_the_default_budget_and_the_records_from_before_it() -> None:
    """Unset, the corrections' budget is 0.1 (or the violations' own where that is larger, so a correction
    weighs at most one violation; 1 with no violation budget at all). A record from before the setting
    counted each correction as one violation, and reads the violations' budget, except where no
    correction was counted."""
    from s3formal.rl.config import DEFAULT_INTERVENTION_BUDGET, correction_weight

    assert DEFAULT_INTERVENTION_BUDGET == 0.1
    assert correction_weight(TrainConfig()) == pytest.approx(0.3)
    assert correction_weight(TrainConfig(intervention_budget=0.06)) == pytest.approx(0.5)
    assert correction_weight(TrainConfig(satisfaction_target=0.8)) == pytest.approx(1.0)
    assert correction_weight(TrainConfig(satisfaction_target=1.0)) == 1.0
    layer = resolve(TrainConfig(env_id="s3formal/Point1D-v0", spec=POINT1D, method="system3")).to_dict()
    del layer["intervention_budget"]
    assert TrainConfig.from_record(layer).intervention_budget == pytest.approx(0.03)
    looser = {**layer, "satisfaction_target": 0.9}
    assert TrainConfig.from_record(looser).intervention_budget == pytest.approx(0.1)
    assert TrainConfig.from_record(layer, ran="off").intervention_budget is None  # auto on Discrete actions
    assert TrainConfig.from_record({**layer, "intervention_cost": False}).intervention_budget is None
    assert TrainConfig.from_record({**layer, "lookahead_credit": "executed"}).intervention_budget is None
    assert TrainConfig.from_record({**layer, "constraint_objective": "fixed"}).intervention_budget is None
    assert TrainConfig.from_record({**layer, "intervention_budget": None}).intervention_budget is None
    # recorded since the seventh defaults, an unset intervention_cost counted nothing: no budget to migrate
    assert TrainConfig.from_record(layer, defaults=7).intervention_budget is None
    counted = TrainConfig.from_record({**layer, "intervention_cost": True}, defaults=7)
    assert counted.intervention_budget == pytest.approx(0.03)
