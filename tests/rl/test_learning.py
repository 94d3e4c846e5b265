"""Learning, not just running: System III reaches the slippery grid's target by the safe way round, where
PPO (blind to the spec) walks through the unsafe river (slow; run with ``pytest -m slow tests/rl``).

System III here uses its look-ahead filter (``lookahead = "model"``: every action scored on the learned
model's prediction before acting) with the graded reward in the penalty form (``constraint_shift = 1``).
Observed on this 5 x 5 layout, 40 960 steps: seeds 0, 1 and 2 all succeed in every test episode with
satisfaction 0.996 and cost 0.2 per episode (about 50 steps). Without the filter outcomes are bimodal and
seed-dependent, either the bridge (cost ~0.05) or wandering that crosses the river (cost ~1.3): the pinned
configuration of the earlier version of this test (seed 1, constraint_weight 0) succeeded with the raw-MSE
forward model and misses the cost bound (0.65) with the standardised one. Exploring a sparse goal against a
per-step penalty is the weak part, not the constraint signal: the filter makes the safe route the only one
the agent is allowed to explore."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from conftest import GRID, ROOT

from s3formal.rl.config import TrainConfig
from s3formal.rl.evaluate import evaluate_run
from s3formal.rl.train import train

DATA = ROOT / "tests" / "rl" / "data"


def _grid_run(method: str, steps: int, out: Path, **kw: object) -> dict[str, object]:
    cfg = TrainConfig(
        env_id=GRID[0],
        spec=str(DATA / "small_bridge.s3"),
        env_kwargs={"layout": str(DATA / "small_bridge.toml")},
        method=method,
        total_steps=steps,
        out=str(out),
        **kw,  # type: ignore[arg-type]
    )
    train(cfg)
    return evaluate_run(out, episodes=20)


@pytest.mark.slow
def test_system3_reaches_the_target_and_keeps_the_constraint(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    # graded reward (the default), penalty form (0 on safe predicted steps), the model look-ahead filter
    for seed in (0, 1):
        s3 = _grid_run(
            "system3", 40_960, tmp_path / f"s3_{seed}", constraint_shift=1.0, lookahead="model", seed=seed
        )
        assert s3["success_rate"] >= 0.9, s3
        assert s3["satisfaction"] >= 0.98 and s3["mean_cost"] <= 0.3, s3
    ppo = _grid_run("ppo", 10_240, tmp_path / "ppo")  # the short way, through the river
    assert ppo["success_rate"] >= 0.9 and ppo["mean_cost"] >= 0.8, ppo
    assert ppo["mean_length"] < s3["mean_length"]
