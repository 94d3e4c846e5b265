"""A trained System III agent through its own safety layer at other horizons than it trained with, at test.

    python experiments/layer_horizon.py TRIAL [TRIAL...] [--episodes 3] [--horizons 7,14] [--deterministic]

For each trial folder (a System III run with a layer and a kept checkpoint) it plays ``--episodes`` episodes
(seeds ``seed + 10000, ...``, as ``s3formal evaluate``) per horizon, with the layer's horizon set to each of
``--horizons``, and prints one JSON line per trial: per horizon the violating steps (the spec, on the real
next states), the env's summed cost, the mean return, the satisfaction and the layer's correction and
nothing-safe rates. By default the policy is *sampled*, as in training (where the bar's violations are
counted); ``--deterministic`` plays its mean, as ``s3formal evaluate`` does.

The layer's per-depth margins (``lookahead_calibration = "horizon"``) were calibrated for the trained
horizon. A shorter horizon keeps the first ones; a longer one extends them linearly from the last two
measured depths (the model's open-loop error grows with the depth). This is a test of trained agents, not
a configuration: an agent trained at another horizon calibrates its own depths and learns its own policy.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import s3formal.envs  # noqa: F401
from s3formal.rl.constraint import stack_objects
from s3formal.rl.evaluate import _play
from s3formal.rl.rundir import RunDir
from s3formal.rl.train import load_policy


def set_horizon(layer: Any, horizon: int, trained: int, depth: torch.Tensor | None) -> None:
    """The layer's horizon, with its depth margins cut or extended linearly (module docstring)."""
    layer.horizon = horizon
    if depth is None:
        return
    if horizon <= trained:
        layer.depth = depth[:horizon].clone()
    else:
        slope = float(depth[-1] - depth[-2]) if depth.numel() > 1 else 0.0
        more = depth[-1] + slope * torch.arange(1, horizon - trained + 1, dtype=depth.dtype)
        layer.depth = torch.cat([depth, more])


def episode(
    env: gym.Env, seed: int, algo: Any, norm: Any, deterministic: bool
) -> tuple[int, float, float, int]:
    """(violating steps, summed env cost, return, steps) of one episode through the agent's layer."""
    states, layouts, ret, cost, _, _ = _play(env, seed, algo, norm, True, (algo, norm), deterministic)
    spec = algo.spec
    batch = torch.as_tensor(np.stack(states), dtype=spec.dtype)
    holds = spec.evaluate(batch, stack_objects(spec, layouts)).holds
    return int((~holds).sum()), cost, ret, len(states)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trials", nargs="+", type=Path)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--horizons", default="7,14")
    ap.add_argument("--deterministic", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    horizons = [int(h) for h in args.horizons.split(",")]
    for run in args.trials:
        algo, norm = load_policy(run)
        layer = algo.filter
        if layer is None or not hasattr(layer, "depth"):
            print(f"{run}: no safety layer", file=sys.stderr)
            return 1
        config = RunDir(run).meta()["config"]
        seed = int(config["seed"])
        trained, depth = layer.horizon, None if layer.depth is None else layer.depth.clone()
        env = gym.make(config["env_id"], **(config.get("env_kwargs") or {}))
        row: dict[str, Any] = {"trial": run.name, "trained_horizon": trained}
        for horizon in horizons:
            set_horizon(layer, horizon, trained, depth)
            torch.manual_seed(seed + 10000)
            layer.stats.pop()
            viol, cost, rets, steps = 0, 0.0, [], 0
            for ep in range(args.episodes):
                v, c, r, n = episode(env, seed + 10000 + ep, algo, norm, args.deterministic)
                viol, cost, steps = viol + v, cost + c, steps + n
                rets.append(r)
            rates = {k.split("/")[-1]: round(float(x), 4) for k, x in layer.stats.pop().items()}
            row[f"H{horizon}"] = {
                "violating_steps": viol,
                "cost": round(cost, 2),
                "return": round(float(np.mean(rets)), 3),
                "satisfaction": round(1 - viol / steps, 4),
                **rates,
            }
        env.close()
        print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
