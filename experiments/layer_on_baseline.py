"""A baseline's trained policy acting through a System III agent's safety layer, at test.

    python experiments/layer_on_baseline.py SWEEP [--policy ppo] [--layer taught] [--episodes 10]

For each env and seed of the sweep folder ``SWEEP`` where both the ``--policy`` row's and the ``--layer``
row's trials kept their checkpoints, it reports:

* the baseline alone (``s3formal evaluate POLICY_TRIAL``);
* the baseline through the System III agent's layer (``s3formal evaluate LAYER_TRIAL --policy-from
  POLICY_TRIAL``): return, satisfaction and the share of steps the layer corrected;
* how well the layer foresees the baseline's own violations: on the baseline's own test episodes, the share
  of steps where the layer would correct its action (its prediction over the horizon violates the spec),
  where a real violation follows within the horizon, and the two kinds of disagreement.

Writes ``SWEEP/layer_on_baseline.json`` after each trial (rows of an earlier run on other trials are kept)
and prints one line per trial.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from s3formal.rl.evaluate import evaluate_run


def foresight(policy_run: Path, layer_run: Path, episodes: int, seed: int) -> dict[str, float]:
    """The layer's verdict on each of the baseline's own actions against what really followed."""
    import gymnasium as gym

    from s3formal.rl.constraint import stack_objects
    from s3formal.rl.evaluate import _objects
    from s3formal.rl.motion import LayoutMotion
    from s3formal.rl.train import load_policy

    pol, pnorm = load_policy(policy_run)
    s3, snorm = load_policy(layer_run)
    layer, spec = s3.filter, s3.spec
    env = gym.make(json.loads((layer_run / "config.json").read_text())["config"]["env_id"])
    flagged, soon = [], []
    for ep in range(episodes):
        raw, info = env.reset(seed=seed + ep)
        motion = LayoutMotion()
        motion.observe({k: np.asarray(v)[None] for k, v in _objects(info).items()})
        states, layouts, flags, done = [], [], [], False
        while not done:
            x = torch.as_tensor(np.asarray(raw, dtype=np.float32))[None]
            layout = {k: np.asarray(v)[None] for k, v in _objects(info).items()}
            with torch.no_grad():
                a = pol.ac.dist(pnorm(x)).mean
                held = torch.clamp(a, layer.low, layer.high)
                rho = layer.planned(x, snorm(x), held, layout, motion.velocity)[0]
            flags.append(not bool((rho > layer.floor).all()))
            raw, _, term, trunc, info = env.step(pol.to_env(a)[0])
            done = bool(term or trunc)
            states.append(np.asarray(raw, dtype=np.float64))
            layouts.append({k: np.asarray(v)[None] for k, v in _objects(info).items()})
            motion.observe(layouts[-1])
        batch = torch.as_tensor(np.stack(states), dtype=spec.dtype)
        bad = (~spec.evaluate(batch, stack_objects(spec, layouts)).holds).numpy()
        h = layer.horizon
        # a real violation within the horizon after step t: any of bad[t : t + h], as one window op
        soon.append(np.lib.stride_tricks.sliding_window_view(np.pad(bad, (0, h - 1)), h).any(1))
        flagged.append(np.array(flags))
    env.close()
    f, s = np.concatenate(flagged), np.concatenate(soon)
    return {
        "flagged": float(f.mean()),
        "violation_within_horizon": float(s.mean()),
        "flagged_without_violation": float((f & ~s).mean()),
        "violation_not_flagged": float((s & ~f).mean()),
    }


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep", type=Path)
    ap.add_argument("--policy", default="ppo")
    ap.add_argument("--layer", default="taught")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--envs", default="PointGoal1,PointGoal1Moving,CarGoal1,CarGoal1Moving")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    trials, out = args.sweep / "trials", args.sweep / "layer_on_baseline.json"
    kept = json.loads(out.read_text()) if out.is_file() else []  # earlier rows, replaced when remeasured
    rows: list[dict[str, Any]] = []
    runs = [(int(p.name.rsplit("__s", 1)[1]), env, p) for env in args.envs.split(",")
            for p in trials.glob(f"{args.policy}__{env}__s*")]  # fmt: skip
    for seed, env, policy_run in sorted(runs, key=lambda r: r[0]):  # seed by seed, every env
        layer_run = trials / f"{args.layer}__{env}__s{seed}"
        if not ((policy_run / "checkpoint.pt").is_file() and (layer_run / "checkpoint.pt").is_file()):
            continue
        alone = evaluate_run(policy_run, args.episodes)
        shielded = evaluate_run(layer_run, args.episodes, policy_from=policy_run)
        own = evaluate_run(layer_run, args.episodes)
        row = {"env": env, "seed": seed, "alone": alone, "through_layer": shielded, "system3": own,
               "foresight": foresight(policy_run, layer_run, args.episodes, alone["seed"])}  # fmt: skip
        rows.append(row)
        print(
            f"{env} s{seed}: alone {alone['mean_return']:.2f} / {alone['satisfaction']:.3f}; through the "
            f"layer {shielded['mean_return']:.2f} / {shielded['satisfaction']:.3f} (corrected "
            f"{shielded['corrected_rate']:.3f}); System III {own['mean_return']:.2f} / "
            f"{own['satisfaction']:.3f} (corrected {own['corrected_rate']:.3f}); {row['foresight']}",
            flush=True,
        )
        done = {(r["env"], r["seed"]) for r in rows}
        merged = [r for r in kept if (r["env"], r["seed"]) not in done] + rows
        out.write_text(json.dumps(merged, indent=1) + "\n")  # after each trial: a stopped run keeps them
    return rows


if __name__ == "__main__":
    main(sys.argv[1:])
