"""System III's imitation of the layer's corrections (``correction_imitation``): at the corrected steps the
policy's mean is pulled towards the executed action,
``kappa * E[1{corrected} 1/2 ||(a' - mu) / sg(sigma)||^2]``, added to every minibatch's loss."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from test_intervention_cost import BANDIT, POINT1D, _corrected, _rollout
from torch.distributions import Categorical, Independent, Normal

from s3formal.errors import ConfigError
from s3formal.rl.config import TrainConfig, inert_fields, resolve
from s3formal.rl.imitation import imitation_loss
from s3formal.rl.train import train


def test_the_loss_is_the_gaussian_nll_of_the_corrected_rows_with_the_deviation_held() -> None:
    mu = torch.tensor([[0.0, 1.0], [0.5, -0.5], [2.0, 0.0]], requires_grad=True)
    log_std = torch.tensor([[0.0, 0.0], [-1.0, 0.0], [0.0, 0.0]], requires_grad=True)
    dist = Independent(Normal(mu, log_std.exp()), 1)
    target = torch.tensor([[1.0, 1.0], [0.0, 0.5], [0.0, 0.0]])
    corrected = torch.tensor([True, True, False])
    loss = imitation_loss(dist, target, corrected)
    # row 0: 1/2 (1^2 + 0); row 1: 1/2 ((0.5 / e^-1)^2 + 1^2); row 2 not corrected; mean over 3 rows
    want = (0.5 * 1.0 + 0.5 * ((0.5 * torch.e) ** 2 + 1.0)) / 3.0
    assert float(loss.detach()) == pytest.approx(want, rel=1e-6)
    loss.backward()
    assert log_std.grad is None  # the deviation is held: no gradient reaches it
    assert mu.grad is not None
    # the gradient descends towards the target on the corrected rows, and is 0 on the others
    assert torch.allclose(mu.grad[0], torch.tensor([-1.0, 0.0]) / 3.0)
    assert torch.allclose(mu.grad[1], torch.tensor([0.5 * torch.e**2, -1.0]) / 3.0)
    assert float(mu.grad[2].abs().sum()) == 0.0


def test_on_categorical_policies_it_is_the_nll_of_the_replaced_actions() -> None:
    logits = torch.tensor([[0.0, 1.0], [2.0, 0.0]])
    dist = Categorical(logits=logits)
    loss = imitation_loss(dist, torch.tensor([0, 1]), torch.tensor([True, False]))
    assert float(loss) == pytest.approx(float(-torch.log_softmax(logits[0], -1)[0]) / 2.0, rel=1e-6)


def test_the_update_adds_kappa_times_the_term_on_the_layers_corrections(tmp_path: Path) -> None:
    """On a rollout the layer corrected about half of, the minibatch loss with ``kappa`` is the one without
    plus ``kappa * L_imitate`` of the executed (clipped) actions at the corrected steps; the term is logged,
    and a step on it moves the policy's mean on the corrected states towards the corrections."""
    algo, buf = _rollout(tmp_path, correction_imitation=2.0)
    algo.process_rollout(buf)  # type: ignore[attr-defined]
    moved = _corrected(buf).reshape(-1)
    assert 0.1 < float(moved.float().mean()) < 0.9
    obs, idx = buf.flat("obs"), buf.valid_indices()  # type: ignore[attr-defined]
    with_term = algo.minibatch_loss(buf)  # type: ignore[attr-defined]
    without = algo.minibatch_loss()  # type: ignore[attr-defined]
    torch.manual_seed(3)
    got, stats = with_term(idx, algo.ac.dist(obs[idx]))  # type: ignore[attr-defined]
    torch.manual_seed(3)
    ref, _ = without(idx, algo.ac.dist(obs[idx]))  # type: ignore[attr-defined]
    target = buf.flat("actions").clamp(-1.0, 1.0)[idx]  # type: ignore[attr-defined]
    term = imitation_loss(algo.ac.dist(obs[idx]), target, moved[idx])  # type: ignore[attr-defined]
    assert float(term.detach()) > 0.0
    assert float(got.detach()) == pytest.approx(float(ref.detach()) + 2.0 * float(term.detach()), rel=1e-5)
    assert float(stats["loss/imitation"]) == pytest.approx(float(term.detach()), rel=1e-6)
    # one gradient step on the term alone: the mean on the corrected states moves towards their targets
    rows = idx[moved[idx]]
    before = algo.ac.dist(obs[rows]).mean.detach()  # type: ignore[attr-defined]
    opt = torch.optim.SGD(algo.ac.parameters(), lr=1e-2)  # type: ignore[attr-defined]
    opt.zero_grad()
    imitation_loss(algo.ac.dist(obs[idx]), target, moved[idx]).backward()  # type: ignore[attr-defined]
    opt.step()
    after = algo.ac.dist(obs[rows]).mean.detach()  # type: ignore[attr-defined]
    goal = buf.flat("actions").clamp(-1.0, 1.0)[rows]  # type: ignore[attr-defined]
    assert float((after - goal).square().sum()) < float((before - goal).square().sum())


def test_on_by_default_at_kappa_one_and_off_at_zero(tmp_path: Path) -> None:
    """Unset (the seventh recommended configuration), the term is on at ``kappa = 1`` wherever the update
    credits the proposals: the same loss as ``correction_imitation = 1``, and logged; 0 turns it off; with
    the executed action's credit there are no corrections known to the update, and no term."""
    algo, buf = _rollout(tmp_path)
    assert algo.cfg.correction_imitation is None  # type: ignore[attr-defined]
    loss = algo.minibatch_loss(buf)  # type: ignore[attr-defined]
    assert type(loss).__name__ == "CorrectionImitation" and loss.kappa == 1.0
    one, buf_one = _rollout(tmp_path / "one", correction_imitation=1.0)
    assert torch.equal(buf_one.actions, buf.actions)  # type: ignore[attr-defined]  # same seed, same rollout
    obs, idx = buf.flat("obs"), buf.valid_indices()  # type: ignore[attr-defined]
    for a in (algo, one):
        a.process_rollout(buf if a is algo else buf_one)  # type: ignore[attr-defined]
    torch.manual_seed(3)
    got, _ = algo.minibatch_loss(buf)(idx, algo.ac.dist(obs[idx]))  # type: ignore[attr-defined]
    torch.manual_seed(3)
    ref, _ = one.minibatch_loss(buf_one)(idx, one.ac.dist(obs[idx]))  # type: ignore[attr-defined]
    assert float(got.detach()) == pytest.approx(float(ref.detach()), rel=1e-6)
    assert algo.update(buf, None)["loss/imitation"] > 0.0  # type: ignore[attr-defined]
    off, buf_off = _rollout(tmp_path / "off", correction_imitation=0.0)
    assert type(off.minibatch_loss(buf_off)).__name__ == "SignalLoss"  # type: ignore[attr-defined]
    off.process_rollout(buf_off)  # type: ignore[attr-defined]
    assert "loss/imitation" not in off.update(buf_off, None)  # type: ignore[attr-defined]
    executed, buf_ex = _rollout(tmp_path / "executed", lookahead_credit="executed")
    assert buf_ex.proposals is None  # type: ignore[attr-defined]
    assert type(executed.minibatch_loss(buf_ex)).__name__ == "SignalLoss"  # type: ignore[attr-defined]


def test_records_from_before_the_seventh_defaults_read_it_off() -> None:
    """A run recorded before the seventh defaults (``defaults`` < 7 or absent) ran without the term: its
    unset field reads 0 wherever the term would act, and stays unset elsewhere (no filter, the executed
    action's credit, ``auto`` on ``Discrete`` actions); recorded since, unset reads unset (kappa 1)."""
    from s3formal.rl.config import imitation_weight

    rec = {"env_id": "s3formal/PointGoal1-v0", "method": "system3", "lookahead": "auto",
           "constraint_objective": "adaptive", "intervention_cost": None, "correction_imitation": None}
    assert TrainConfig.from_record(rec, ran="project", defaults=5).correction_imitation == 0.0
    assert TrainConfig.from_record(rec, ran="project").correction_imitation == 0.0
    assert TrainConfig.from_record({**rec, "constraint_objective": "fixed"}).correction_imitation == 0.0
    assert TrainConfig.from_record(rec, ran="off", defaults=5).correction_imitation is None
    assert TrainConfig.from_record({**rec, "lookahead": "off"}, defaults=5).correction_imitation is None
    assert TrainConfig.from_record({**rec, "lookahead": "model"}, defaults=5).correction_imitation is None
    executed = {**rec, "lookahead_credit": "executed"}
    assert TrainConfig.from_record(executed, defaults=5).correction_imitation is None
    assert TrainConfig.from_record({**rec, "method": "ppo"}, defaults=5).correction_imitation is None
    kept = TrainConfig.from_record({**rec, "correction_imitation": 2.0}, defaults=5)
    assert kept.correction_imitation == 2.0
    assert TrainConfig.from_record(rec, ran="project", defaults=6).correction_imitation == 0.0  # the sixth
    new = TrainConfig.from_record(rec, ran="project", defaults=7)
    assert new.correction_imitation is None and imitation_weight(new) == 1.0
    assert imitation_weight(TrainConfig(correction_imitation=0.0)) == 0.0


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ({"correction_imitation": -1.0}, "must be a number >= 0"),
        ({"correction_imitation": True}, "must be a number >= 0"),
        ({"correction_imitation": float("nan")}, "must be a number >= 0"),
        ({"method": "ppo-lag"}, "acts on System III only"),
        ({"lookahead": "off"}, "teaches a look-ahead filter's corrections"),
        ({"lookahead": "model"}, "needs the update to credit the policy's proposals"),
        ({"lookahead_credit": "executed"}, "needs the update to credit the policy's proposals"),
    ],
)
def test_refused_where_it_would_not_act(tmp_path: Path, extra: dict[str, object], message: str) -> None:
    base: dict[str, object] = {"env_id": "s3formal/Point1D-v0", "spec": POINT1D, "method": "system3",
                               "out": str(tmp_path), "correction_imitation": 0.5}
    with pytest.raises(ConfigError, match=f"^correction_imitation: {message}"):
        resolve(TrainConfig(**{**base, **extra}))  # type: ignore[arg-type]
    ok = resolve(TrainConfig(**{**base, "constraint_objective": "fixed"}))  # type: ignore[arg-type]
    assert ok.correction_imitation == 0.5
    assert "correction_imitation" in inert_fields(TrainConfig(lookahead="off"))


def test_on_discrete_actions_auto_runs_no_layer_and_refuses_it(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="^correction_imitation: lookahead = 'auto' runs no filter"):
        train(TrainConfig(out=str(tmp_path), num_envs=2, num_steps=16, total_steps=32,
                          correction_imitation=1.0, **BANDIT))  # type: ignore[arg-type]


def test_a_taught_policy_needs_fewer_corrections(tmp_path: Path) -> None:
    """Learning, on Point1D (the reward grows with x, the spec keeps x <= 0.6): with the
    corrections neither priced nor taught, the policy keeps proposing what the layer must correct (about
    70% of the steps by the end of 8,192 steps); taught (``kappa = 1``), it proposes what the layer would
    execute, and the layer corrects far fewer of its proposals (about 40%)."""

    def late_override_rate(kappa: float) -> float:
        out = tmp_path / f"k{kappa}"
        train(TrainConfig(env_id="s3formal/Point1D-v0", spec=POINT1D, method="system3", total_steps=8192,
                          out=str(out), seed=0, intervention_cost=False, correction_imitation=kappa))
        rows = [json.loads(line) for line in (out / "updates.jsonl").read_text().splitlines()]
        return sum(r["lookahead/override_rate"] for r in rows[-4:]) / 4

    untaught, taught = late_override_rate(0.0), late_override_rate(1.0)
    assert untaught > 0.5
    assert taught < 0.8 * untaught
