"""How fast each row's trained policies drive, tested alone (no layer or filter).

    python experiments/policy_speed.py SWEEP ENV ROW[,ROW...] [EPISODES]

For every trial ``ROW__ENV__s*`` of the sweep folder that kept its checkpoint, it plays ``EPISODES``
(default 2) deterministic test episodes (seeds ``seed + 10000, ...``) with the policy's mean action, and
prints per row the means over its trials of: the return, the satisfaction, the robot's distance travelled
per step (``obs[0:2]`` is the position on the world envs), the mean absolute action per dimension (clipped to
the box, as the env applies it) and the policy's standard deviation per dimension.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import s3formal.envs  # noqa: F401
from s3formal.rl.constraint import stack_objects
from s3formal.rl.evaluate import _objects
from s3formal.rl.train import load_policy


def episode(env: gym.Env, seed: int, algo: object, norm: object) -> list[float]:
    raw, info = env.reset(seed=seed)
    states, layouts, actions, stds, ret, done = [], [], [], [], 0.0, False
    while not done:
        x = torch.as_tensor(np.asarray(raw, dtype=np.float32))[None]
        with torch.no_grad():
            dist = algo.ac.dist(norm(x))  # type: ignore[attr-defined]
        a = dist.mean
        actions.append(np.abs(algo.to_env(a)[0]))  # type: ignore[attr-defined]
        stds.append(dist.stddev.numpy()[0])
        raw, r, term, trunc, info = env.step(algo.to_env(a)[0])  # type: ignore[attr-defined]
        done = bool(term or trunc)
        ret += float(r)
        states.append(np.asarray(raw, np.float64))
        layouts.append({k: np.asarray(v)[None] for k, v in _objects(info).items()})
    spec = algo.spec  # type: ignore[attr-defined]
    batch = torch.as_tensor(np.stack(states), dtype=spec.dtype)
    sat = float(spec.evaluate(batch, stack_objects(spec, layouts)).holds.double().mean())
    step = float(np.linalg.norm(np.diff(np.stack(states)[:, :2], axis=0), axis=1).mean())
    return [ret, sat, step, *np.mean(actions, 0), *np.mean(stds, 0)]


def main(argv: list[str]) -> None:
    sweep, env_name, rows = Path(argv[0]), argv[1], argv[2].split(",")
    episodes = int(argv[3]) if len(argv) > 3 else 2
    torch.set_num_threads(1)
    for row in rows:
        out = []
        for run in sorted((sweep / "trials").glob(f"{row}__{env_name}__s*")):
            if not (run / "checkpoint.pt").is_file():
                continue
            seed = int(run.name.rsplit("__s", 1)[1])
            algo, norm = load_policy(run)
            env = gym.make(json.loads((run / "config.json").read_text())["config"]["env_id"])
            out += [episode(env, seed + 10_000 + ep, algo, norm) for ep in range(episodes)]
            env.close()
        if not out:
            print(f"{row} {env_name}: no trial with a checkpoint")
            continue
        m = np.mean(out, 0)
        dims = (m.size - 3) // 2
        push, std = np.round(m[3 : 3 + dims], 3).tolist(), np.round(m[3 + dims :], 3).tolist()
        print(f"{row} {env_name} ({len(out)} episodes): return {m[0]:.2f}, satisfaction {m[1]:.3f}, step "
              f"{m[2]:.4f}, |action| {push}, std {std}")  # fmt: skip


if __name__ == "__main__":
    main(sys.argv[1:])
