"""Learning, not just running: System III reaches the slippery grid's target while keeping the constraint,
where PPO (blind to the spec) walks through the unsafe river (slow; run with ``pytest -m slow tests/rl``).

System III uses the paper preset's fixed objective with the graded reward in the penalty form
(``constraint_shift = 1``; the numbers below were measured before the recommended adaptive preset existed)
and a look-ahead filter:
``lookahead = "exact"`` scores every action on the grid's known transition probabilities (the shield),
``"model"`` on the learned model's prediction. Observed on this 5 x 5 layout, 40 960 steps, seeds 0-5
(success rate / satisfaction / cost per episode), at the commit of this test:

* ``exact``: every seed 1.0 / 0.989-0.995 / 0.05-0.1 (asserted per seed).
* ``model``: success 0.95, 0.65, 0.95, 0.75, 0.6, 0.0; satisfaction 0.977-0.997; cost 0.1-2.0. The learned
  model predicts the mean next state, so the filter cannot see a slip's risk, and exploring a sparse goal
  against a per-step penalty is seed-dependent. Single seeds flip between versions whose updates differ
  only by floating-point rounding (an earlier version had seeds 0-2 at 1.0 / 0.996 / 0.2), so only the
  means over seeds 0-2 are asserted, with room: satisfaction at least 0.98 and at least PPO's, and a
  success rate of at least 0.5.

PPO: success 1.0 and cost >= 0.8 per episode in 10 240 steps, by the short way through the river."""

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
    ppo = _grid_run("ppo", 10_240, tmp_path / "ppo")  # the short way, through the river
    assert ppo["success_rate"] >= 0.9 and ppo["mean_cost"] >= 0.8, ppo
    shield, model = [], []
    for seed in (0, 1, 2):
        for lookahead, runs in (("exact", shield), ("model", model)):
            out = tmp_path / f"s3_{lookahead}_{seed}"
            runs.append(
                _grid_run(
                    "system3",
                    40_960,
                    out,
                    preset="paper",
                    constraint_shift=1.0,
                    lookahead=lookahead,
                    seed=seed,
                )
            )
    for r in shield:  # the known model: every seed reaches the target and almost never slips in
        assert r["success_rate"] >= 0.9 and r["satisfaction"] >= 0.98 and r["mean_cost"] <= 0.3, r

    def mean(key: str) -> float:
        return sum(float(r[key]) for r in model) / len(model)  # type: ignore[arg-type]

    # the learned model: on average over the seeds, the spec holds on 98% of the steps (and more often
    # than for PPO), and the target is reached
    assert mean("satisfaction") >= max(0.98, float(ppo["satisfaction"])), model  # type: ignore[arg-type]
    assert mean("success_rate") >= 0.5, model
