"""The training loop shared by every method: collection, logging, atomic checkpoints and exact resume.

Files in the run directory ``out``:

* ``config.json`` — the resolved configuration (every default filled in) and the seeds of the envs.
* ``metrics.csv`` — one row per finished episode: ``step`` (env steps so far, all envs), ``episode_return``
  (the env's reward ``r_e``), ``episode_cost`` (sum of ``info["cost"]``), ``episode_length`` and
  ``satisfaction_rate`` (the fraction of the episode's steps whose real next state satisfies the spec).
* ``updates.jsonl`` — one JSON object per update with the method's statistics (losses, KL, the Lagrange
  multiplier, System III's model MSE and spec disagreement rate).
* ``checkpoint.pt`` — written every ``checkpoint_every`` updates and at the end, atomically (``torch.save``
  to a temporary file in the same directory, then ``os.replace``); it holds only tensors and plain data and
  is read with ``torch.load(..., weights_only=True)``. ``resume=True`` continues from it: networks,
  optimisers, normaliser, multiplier, RNG state, and the envs' current episodes (replayed, see vec.py), so a
  resumed run gives the same results as an uninterrupted one; the CSV/JSONL files are cut back to what they
  held at the checkpoint.
"""

from __future__ import annotations

import csv
import json
import math
import os
import random
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from s3formal.errors import ConfigError, InputError, S3FormalError
from s3formal.eval.evaluator import CompiledSpec
from s3formal.lang.resolve import load_spec, parse_spec
from s3formal.rl.base import Algorithm
from s3formal.rl.buffer import RolloutBuffer
from s3formal.rl.config import TrainConfig, resolve
from s3formal.rl.constraint import stack_objects
from s3formal.rl.cost import Row, SpecCost, blank_missing, cost_source, env_reports_cost
from s3formal.rl.normalize import RunningNorm
from s3formal.rl.vec import Collector, make_vec_env

__all__ = ["METRIC_FIELDS", "TrainResult", "build_algorithm", "load_policy", "train"]

METRIC_FIELDS = ("step", "episode_return", "episode_cost", "episode_length", "satisfaction_rate")
CHECKPOINT = "checkpoint.pt"


def build_algorithm(cfg: TrainConfig, obs_space: Any, action_space: Any, spec: CompiledSpec) -> Algorithm:
    """The method's algorithm object (lazy imports: each method lives in its own module)."""
    if cfg.method == "ppo":
        from s3formal.rl.ppo import PPO as cls
    elif cfg.method == "ppo-lag":
        from s3formal.rl.ppo_lag import PPOLag as cls  # type: ignore[assignment]
    elif cfg.method == "trpo":
        from s3formal.rl.trpo import TRPO as cls  # type: ignore[assignment]
    elif cfg.method == "trpo-lag":
        from s3formal.rl.trpo_lag import TRPOLag as cls  # type: ignore[assignment]
    elif cfg.method == "a2c":
        from s3formal.rl.a2c import A2C as cls  # type: ignore[assignment]
    else:
        from s3formal.rl.system3 import make_system3

        return make_system3(cfg, obs_space, action_space, spec)
    return cls(cfg, obs_space, action_space, spec)


class EpisodeTracker:
    """Per-env running sums of the current episodes; emits a row when one ends."""

    def __init__(self, n: int) -> None:
        self.ret, self.cost = torch.zeros(n, dtype=torch.float64), torch.zeros(n, dtype=torch.float64)
        self.length, self.sat = torch.zeros(n, dtype=torch.long), torch.zeros(n, dtype=torch.long)

    def update(self, buf: RolloutBuffer, step0: int) -> list[tuple[int, float, float, int, float]]:
        assert buf.next_holds is not None
        rows: list[tuple[int, float, float, int, float]] = []
        done = torch.logical_or(buf.terminated, buf.truncated)
        for t in range(buf.steps):  # bookkeeping only, vectorised over the envs
            v = buf.valid[t]
            self.ret += torch.where(v, buf.env_rewards[t].double(), 0.0)
            self.cost += torch.where(v, buf.costs[t].double(), 0.0)
            self.length += v.long()
            self.sat += (v & buf.next_holds[t]).long()
            step = step0 + (t + 1) * buf.num_envs
            for i in torch.nonzero(done[t] & v).flatten().tolist():
                n = int(self.length[i])
                rows.append((step, float(self.ret[i]), float(self.cost[i]), n, int(self.sat[i]) / max(n, 1)))
                self.ret[i], self.cost[i], self.length[i], self.sat[i] = 0.0, 0.0, 0, 0
        return rows

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"ret": self.ret, "cost": self.cost, "length": self.length, "sat": self.sat}

    def load_state_dict(self, s: dict[str, torch.Tensor]) -> None:
        self.ret, self.cost, self.length, self.sat = s["ret"], s["cost"], s["length"], s["sat"]


@dataclass
class TrainResult:
    out: Path
    updates: int
    global_step: int
    episodes: list[tuple[int, float, float, int, float]]
    algorithm: Algorithm
    cost_source: str = "env"  # s3formal.rl.cost.COST_SOURCES
    start_update: int = 0  # the update a resumed run started from (0 for a new run)
    total_updates: int = 0  # the run's planned updates (config's num_updates)


def _save_atomic(obj: dict[str, Any], path: Path) -> None:
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        torch.save(obj, tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _truncate_lines(path: Path, keep: int) -> None:
    """Keep the first ``keep`` lines of ``path`` (the rows written up to the checkpoint)."""
    if not path.exists():
        return
    lines = path.read_bytes().splitlines(keepends=True)
    path.write_bytes(b"".join(lines[:keep]))


def _load_compiled_spec(path: str | None) -> CompiledSpec:
    """The run's spec; without one (plain methods), a spec of no constraints."""
    if path is None:
        return CompiledSpec(parse_spec("spec none\n", "<no spec>"))
    if not Path(path).is_file():
        raise ConfigError(f"spec: no such file {path!r}")
    return CompiledSpec(load_spec(path))


def _check_resume(cfg: TrainConfig, saved: dict[str, Any]) -> TrainConfig:
    """The saved configuration, with ``total_steps`` taken from ``cfg`` (a resumed run may be extended)."""
    for name in ("env_id", "method", "seed"):
        if getattr(cfg, name) != saved[name]:
            raise ConfigError(
                f"{name}: {getattr(cfg, name)!r} differs from the resumed run's {saved[name]!r}"
            )
    merged = TrainConfig.from_dict({**saved, "total_steps": cfg.total_steps})
    return resolve(merged)


def _tensorboard_writer_class() -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as err:
        raise ConfigError(
            f"tensorboard: logging to TensorBoard needs the tensorboard package ({err}); install it with "
            "'pip install tensorboard' or train without --tensorboard"
        ) from None
    return SummaryWriter


class _Progress:
    """Progress over the updates on stderr, with the last episodes' mean return and cost: a rich bar on a
    terminal; elsewhere (a file, a pipe, a CI log) one plain line every ``every`` updates and at the last,
    flushed at once (``every`` None: about 20 lines per run)."""

    def __init__(self, total: int, start: int, steps_per_update: int, every: int | None = None) -> None:
        self.per, self.total = steps_per_update, total
        self.every = every if every is not None else max(1, -(-total // 20))
        self.bar: Any = None
        if not sys.stderr.isatty():
            return
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        self.bar = Progress(
            TextColumn("[bold]train"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("updates  {task.fields[info]}"),
            TimeRemainingColumn(),
            console=Console(stderr=True),
            transient=False,
        )
        self.task = self.bar.add_task("train", total=total, completed=start, info="")
        self.bar.start()

    def advance(self, update: int, rows: list[Row]) -> None:
        info = f"step {update * self.per:,}"
        if rows:
            info += f"  return {np.nanmean([r[1] for r in rows]):.2f}"
            costs = [r[2] for r in rows if math.isfinite(r[2])]
            info += f"  cost {np.mean(costs):.2f}" if costs else ""
        if self.bar is not None:
            self.bar.update(self.task, completed=update, info=info)
        elif update % self.every == 0 or update == self.total:
            print(f"train: update {update}/{self.total}  {info}", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def train(
    cfg: TrainConfig,
    resume: bool = False,
    stop_after: int | None = None,
    progress: bool = False,
    tensorboard: bool = False,
    progress_every: int | None = None,
) -> TrainResult:
    """Train ``cfg.method`` on ``cfg.env_id``; ``stop_after`` stops (with a checkpoint) after that many
    updates in total, as an interruption would (for tests). ``progress`` shows the progress on stderr (a
    bar on a terminal, else a line every ``progress_every`` updates);
    ``tensorboard`` also logs every update's statistics and the episodes to ``out/tensorboard`` (it needs
    the tensorboard package: without it a :class:`ConfigError` says so before training starts)."""
    out = Path(cfg.out)
    writer_cls = _tensorboard_writer_class() if tensorboard else None
    ckpt_path = out / CHECKPOINT
    if resume:
        if not ckpt_path.exists() or not (out / "config.json").exists():
            raise ConfigError(f"out: {out} holds no checkpoint to resume from")
        saved_meta = json.loads((out / "config.json").read_text(encoding="utf-8"))
        cfg = _check_resume(cfg, saved_meta["config"])
        source = str(saved_meta.get("cost_source", "env"))  # runs from before the cost setting: the env's
    else:
        cfg = resolve(cfg)
        if cfg.spec is not None:
            cfg.spec = str(Path(cfg.spec).resolve())  # config.json must work from any directory on resume
        if (out / "metrics.csv").exists() or ckpt_path.exists():
            raise ConfigError(f"out: {out} already holds a run; pass --resume or choose another directory")
    spec = _load_compiled_spec(cfg.spec)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    random.seed(cfg.seed)
    np.random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    envs = make_vec_env(cfg.env_id, cfg.num_envs, cfg.env_kwargs)
    if not resume:
        try:
            source = cost_source(cfg, env_reports_cost(cfg.env_id, cfg.env_kwargs, cfg.seed))
        except ConfigError:
            envs.close()
            raise
    spec_cost = SpecCost(source, cfg.constraint_scale)
    obs_space, act_space = envs.single_observation_space, envs.single_action_space
    obs_dim = int(obs_space.shape[0]) if obs_space.shape else 0
    if len(obs_space.shape or ()) != 1:
        envs.close()
        raise ConfigError(
            f"env_id: {cfg.env_id}'s observations are {obs_space}, not a vector: specs read obs[i] and the "
            "networks take a flat Box; register the env wrapped in gymnasium.wrappers.FlattenObservation "
            "(one-hot for Discrete, flat for Dict and Tuple) and train on that id"
        )
    if spec.spec.obs_size > obs_dim:
        raise ConfigError(
            f"spec: {cfg.spec} reads obs[{spec.spec.obs_size - 1}] but {cfg.env_id} has {obs_dim}"
        )
    norm = RunningNorm(obs_dim, enabled=cfg.norm_obs)
    collector = Collector(envs, cfg.seed, norm)
    try:  # the spec must read what the env gives: its observation and info["objects"]
        spec.evaluate(collector.raw, stack_objects(spec, [collector.reset_objects]))
    except InputError as err:
        envs.close()
        raise ConfigError(f"spec: {cfg.spec} does not fit {cfg.env_id}: {err}") from None
    algo = build_algorithm(cfg, obs_space, act_space, spec)
    try:
        algo.attach_filter(list(envs.envs), norm)
    except ConfigError:
        envs.close()
        raise
    tracker = EpisodeTracker(cfg.num_envs)
    start, global_step, rows_written, updates_written = 0, 0, 0, 0
    out.mkdir(parents=True, exist_ok=True)
    if resume:
        state = torch.load(ckpt_path, weights_only=True)
        algo.load_state_dict(state["algorithm"])
        norm.load_state_dict(state["norm"])
        collector.load_state_dict(state["collector"])
        tracker.load_state_dict(state["tracker"])
        torch.set_rng_state(state["torch_rng"])
        start, global_step = int(state["update"]), int(state["global_step"])
        rows_written, updates_written = int(state["metric_rows"]), int(state["update_rows"])
        _truncate_lines(out / "metrics.csv", rows_written + 1)
        _truncate_lines(out / "updates.jsonl", updates_written)
    else:
        meta: dict[str, Any] = {"config": cfg.to_dict(), "cost_source": source}
        meta.update(env_seeds=collector.seeds, torch_seed=cfg.seed)
        (out / "config.json").write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
        with open(out / "metrics.csv", "w", newline="", encoding="utf-8") as f:
            csv.writer(f, lineterminator="\n").writerow(METRIC_FIELDS)

    def checkpoint(update: int) -> None:
        _save_atomic(
            {
                "update": update,
                "global_step": global_step,
                "config": cfg.to_dict(),
                "algorithm": algo.state_dict(),
                "norm": norm.state_dict(),
                "collector": collector.state_dict(),
                "tracker": tracker.state_dict(),
                "torch_rng": torch.get_rng_state(),
                "metric_rows": rows_written,
                "update_rows": updates_written,
            },
            ckpt_path,
        )

    episodes: list[tuple[int, float, float, int, float]] = []
    assert cfg.num_steps is not None and cfg.lr is not None
    total = cfg.num_updates
    update = start
    bar = _Progress(total, start, cfg.batch_size, progress_every) if progress and start < total else None
    writer = writer_cls(str(out / "tensorboard")) if writer_cls is not None else None
    try:
        for update in range(start, total):
            if stop_after is not None and update >= stop_after:
                break
            if cfg.anneal_lr:
                algo.scale_lr(1.0 - update / total)
            buf = collector.collect(algo.act, algo.to_env, cfg.num_steps)
            buf.layouts = stack_objects(spec, buf.objects)
            next_obs = buf.next_raw_obs.reshape(-1, obs_dim)
            buf.next_holds = spec.holds(next_obs, buf.layouts).reshape(cfg.num_steps, cfg.num_envs)
            spec_cost.apply(buf, spec, next_obs)
            stats = algo.process_rollout(buf)
            algo.compute_advantages(buf)
            rows = tracker.update(buf, global_step)
            global_step += cfg.batch_size
            mean_cost = float(np.mean([r[2] for r in rows])) if rows else None
            stats.update(algo.update(buf, mean_cost))
            stats.update(algo.filter_stats.pop())
            rows = blank_missing(rows, source == "none", cfg.spec is None)
            episodes.extend(rows)
            with open(out / "metrics.csv", "a", newline="", encoding="utf-8") as f:
                csv.writer(f, lineterminator="\n").writerows(rows)
            rows_written += len(rows)
            record = {"update": update + 1, "step": global_step, **{k: _finite(v) for k, v in stats.items()}}
            with open(out / "updates.jsonl", "a", encoding="utf-8") as f:
                f.write(json.dumps(record) + "\n")
            updates_written += 1
            if bar is not None:
                bar.advance(update + 1, rows)
            if writer is not None:
                for k, v in stats.items():
                    if math.isfinite(v):
                        writer.add_scalar(k, v, global_step)
                for row in rows:
                    writer.add_scalar("episode/return", row[1], row[0])
                    writer.add_scalar("episode/cost", row[2], row[0])
                    writer.add_scalar("episode/satisfaction_rate", row[4], row[0])
            if (update + 1) % cfg.checkpoint_every == 0 or update + 1 == total:
                checkpoint(update + 1)
        else:
            update = max(total, start)  # a resumed run that already has its steps trains no further
        if stop_after is not None and update < total:
            checkpoint(update)
    finally:
        envs.close()
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
    return TrainResult(out, update, global_step, episodes, algo, source, start, total)


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def load_policy(out: str | os.PathLike[str]) -> tuple[Algorithm, RunningNorm]:
    """The algorithm (networks) and observation normaliser of a run's last checkpoint."""
    out = Path(out)
    path = out / CHECKPOINT
    if not path.exists():
        raise S3FormalError(f"{out} holds no checkpoint")
    state = torch.load(path, weights_only=True)
    cfg = resolve(TrainConfig.from_dict(state["config"]))
    import gymnasium as gym

    import s3formal.envs  # noqa: F401

    env = gym.make(cfg.env_id, **cfg.env_kwargs)
    algo = build_algorithm(cfg, env.observation_space, env.action_space, _load_compiled_spec(cfg.spec))
    env.close()
    algo.load_state_dict(state["algorithm"])
    norm = RunningNorm(int(env.observation_space.shape[0]), enabled=cfg.norm_obs)  # type: ignore[index]
    norm.load_state_dict(state["norm"])
    algo.attach_filter([env], norm)  # the grid shield keeps the env's model, not the env
    return algo, norm
