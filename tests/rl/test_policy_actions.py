"""A2C's and TRPO's updates take the actions the log-probabilities are of (``buf.policy_actions()``): the
policy's own proposals where a filter kept them (the layer's ``proposal`` credit), not the executed
actions. PPO's is checked in test_safety_layer.py."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest
import torch

from s3formal import CompiledSpec, load_spec
from s3formal.rl.a2c import a2c_update
from s3formal.rl.config import TrainConfig, resolve
from s3formal.rl.normalize import RunningNorm
from s3formal.rl.train import build_algorithm
from s3formal.rl.trpo import trpo_step
from s3formal.rl.vec import Collector, make_vec_env

ROOT = Path(__file__).resolve().parents[2]
POINT1D = str(ROOT / "specs" / "point1d.s3")


def _with_proposals(method: str, tmp_path: Path) -> tuple[Any, Any]:
    """A rollout of 2 x 16 Point1D steps whose kept proposals differ from the executed actions, with the
    log-probabilities of the proposals (what a filter's ``proposal`` credit stores)."""
    torch.manual_seed(0)
    cfg = resolve(TrainConfig(env_id="s3formal/Point1D-v0", spec=POINT1D, method=method, out=str(tmp_path),
                              num_envs=2, num_steps=16))
    env = gym.make(cfg.env_id)
    algo = build_algorithm(cfg, env.observation_space, env.action_space, CompiledSpec(load_spec(POINT1D)))
    buf = Collector(make_vec_env(cfg.env_id, 2), 0, RunningNorm(2, enabled=False)).collect(
        algo.act, algo.to_env, 16
    )
    with torch.no_grad():
        buf.proposals = buf.actions + 1.0
        buf.logprobs = algo.ac.dist(buf.obs.reshape(32, -1)).log_prob(buf.flat("proposals")).reshape(16, 2)
    algo.compute_advantages(buf)
    return algo, buf


def test_a2c_policy_loss_is_of_the_proposals(tmp_path: Path) -> None:
    algo, buf = _with_proposals("a2c", tmp_path)
    adv = buf.flat("advantages")
    with torch.no_grad():
        dist = algo.ac.dist(buf.flat("obs"))
        want = -(dist.log_prob(buf.flat("proposals")) * adv).mean().item()
        executed = -(dist.log_prob(buf.flat("actions")) * adv).mean().item()
    assert abs(want - executed) > 1e-4 * abs(want)
    assert a2c_update(algo, buf, adv)["loss/policy"] == pytest.approx(want, rel=1e-6)


def test_trpo_surrogate_is_of_the_proposals(tmp_path: Path) -> None:
    """Every log-probability TRPO's step evaluates is of the proposals."""
    algo, buf = _with_proposals("trpo", tmp_path)
    seen: list[torch.Tensor] = []
    dist_of = algo.ac.dist

    def spying(obs: torch.Tensor) -> Any:
        d = dist_of(obs)
        log_prob = d.log_prob

        def record(value: torch.Tensor) -> torch.Tensor:
            seen.append(value.detach().clone())
            return log_prob(value)

        d.log_prob = record
        return d

    algo.ac.dist = spying
    trpo_step(algo, buf, buf.flat("advantages"))
    assert seen and all(torch.equal(v, buf.flat("proposals")) for v in seen)
