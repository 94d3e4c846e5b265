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

import os
import random
from collections.abc import Callable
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
from s3formal.rl.callbacks import (
    Callback,
    Checkpointer,
    CsvLog,
    JsonlLog,
    Progress,
    ProgressLog,
    TensorBoardLog,
)
from s3formal.rl.config import DEFAULTS_VERSION, TrainConfig, resolve
from s3formal.rl.constraint import stack_objects
from s3formal.rl.cost import Row, SpecCost, blank_missing, cost_source, env_reports_cost
from s3formal.rl.filters import effective_lookahead
from s3formal.rl.normalize import RunningNorm
from s3formal.rl.rundir import CHECKPOINT, METRIC_FIELDS, RunDir, file_sha256
from s3formal.rl.vec import Collector, make_vec_env

__all__ = ["CHECKPOINT", "METRIC_FIELDS", "TrainResult", "build_algorithm", "load_policy", "train"]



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
        from s3formal.rl.system3 import System3 as cls  # type: ignore[assignment]
    return cls(cfg, obs_space, action_space, spec)


def attach_filter(algo: Algorithm, envs: list[Any], norm: RunningNorm) -> None:
    """Give ``algo`` the run's look-ahead filter (filters.py) for ``envs``, on System III's forward model
    when the algorithm has one."""
    from s3formal.rl.filters import make_filter

    signal = getattr(algo, "signal", None)  # System III's ConstraintSignal
    predict, model = (signal.predict_frozen, signal.model) if signal is not None else (None, None)
    algo.set_filter(make_filter(algo.cfg, algo.spec, envs, algo.action_space, norm, predict, model))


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
    stopped: bool = False  # ended early because ``stop`` asked for it


def _load_compiled_spec(path: str | None) -> CompiledSpec:
    """The run's spec; without one (plain methods), a spec of no constraints."""
    if path is None:
        return CompiledSpec(parse_spec("spec none\n", "<no spec>"))
    if not Path(path).is_file():
        raise ConfigError(f"spec: no such file {path!r}")
    return CompiledSpec(load_spec(path))


def _check_resume(
    cfg: TrainConfig,
    saved: dict[str, Any],
    ran: str | None = None,
    digest: str | None = None,
    defaults: int | None = None,
) -> TrainConfig:
    """The saved configuration, with ``total_steps`` taken from ``cfg`` (a resumed run may be extended);
    ``ran``, ``defaults``: the look-ahead mode and the defaults' generation it recorded
    (``TrainConfig.from_record``); ``digest``: its spec's SHA-256.
    ``cfg.spec`` may name the run's spec at another path (the run's folder or checkout moved) where its
    text is the recorded one (:func:`_resumed_spec`)."""
    for name in ("env_id", "method", "seed"):
        if getattr(cfg, name) != saved[name]:
            raise ConfigError(
                f"{name}: {getattr(cfg, name)!r} differs from the resumed run's {saved[name]!r}"
            )
    spec = _resumed_spec(cfg.spec, saved.get("spec"), digest)
    merged = TrainConfig.from_record(
        {**saved, "total_steps": cfg.total_steps, "spec": spec}, ran=ran, defaults=defaults
    )
    return resolve(merged)


def _resumed_spec(given: str | None, recorded: str | None, digest: str | None) -> str | None:
    """The spec a resumed run reads: the recorded one (config.json's, absolute), or ``given`` where that
    names another file with the recorded text (SHA-256 ``digest``; a record without a digest: only where
    the recorded file is gone). Refused: another text, and a recorded spec that is gone with none given."""
    if recorded is None:
        if given is not None:
            raise ConfigError(f"spec: the resumed run was trained without a spec; {given!r} was given")
        return None
    here = Path(recorded).is_file()
    if given is None or Path(given).resolve() == Path(recorded).resolve():
        if not here:
            hint = f" (sha256 {digest[:12]}...)" if digest else ""
            raise ConfigError(
                f"spec: the resumed run's spec {recorded!r} is not there (config.json names it relative to "
                f"the run's folder, so a folder moved without its checkout loses it): pass --spec FILE with "
                f"the same text{hint}"
            )
        return recorded
    if not Path(given).is_file():
        raise ConfigError(f"spec: no such file {given!r}")
    if digest is not None and file_sha256(given) != digest:
        raise ConfigError(
            f"spec: {given!r} is not the text the resumed run was trained with (sha256 {digest[:12]}...); "
            "a changed spec is a new run: train it in another --out"
        )
    if digest is None and here:
        raise ConfigError(
            f"spec: {given!r} differs from the resumed run's {recorded!r} (its record has no digest to "
            "compare their texts by)"
        )
    return str(Path(given).resolve())


def _resolve_run(cfg: TrainConfig, run_dir: RunDir, resume: bool) -> tuple[TrainConfig, str | None]:
    """The configuration to train (resolved; on resume, the saved one extended to ``cfg.total_steps``) and
    the recorded cost source (None for a new run: it is decided once the env exists)."""
    if resume:
        if not run_dir.can_resume():
            raise ConfigError(f"out: {run_dir.path} holds no checkpoint to resume from")
        meta = run_dir.meta()
        out = _check_resume(
            cfg, meta["config"], meta.get("lookahead"), meta.get("spec_sha256"), meta.get("defaults")
        )
        if out.spec is not None and Path(out.spec).resolve() != Path(meta["config"]["spec"]).resolve():
            run_dir.relocate_spec(out.spec)  # the same text at its new path: config.json names that
        return out, str(meta.get("cost_source", "env"))
    cfg = resolve(cfg)
    if cfg.spec is not None:
        cfg.spec = str(Path(cfg.spec).resolve())  # config.json must work from any directory on resume
    if run_dir.has_run():
        raise ConfigError(
            f"out: {run_dir.path} already holds a run; pass --resume or choose another directory"
        )
    return cfg, None


def _check_fit(cfg: TrainConfig, spec: CompiledSpec, obs_space: Any, collector: Collector) -> None:
    """The env must give what the spec reads: a flat observation vector, long enough, and the objects."""
    if len(obs_space.shape or ()) != 1:
        raise ConfigError(
            f"env_id: {cfg.env_id}'s observations are {obs_space}, not a vector: specs read obs[i] and the "
            "networks take a flat Box; register the env wrapped in gymnasium.wrappers.FlattenObservation "
            "(one-hot for Discrete, flat for Dict and Tuple) and train on that id"
        )
    obs_dim = int(obs_space.shape[0])
    if spec.spec.obs_size > obs_dim:
        raise ConfigError(
            f"spec: {cfg.spec} reads obs[{spec.spec.obs_size - 1}] but {cfg.env_id} has {obs_dim}"
        )
    try:
        spec.evaluate(collector.raw, stack_objects(spec, [collector.reset_objects]))
    except InputError as err:
        raise ConfigError(f"spec: {cfg.spec} does not fit {cfg.env_id}: {err}") from None


def train(
    cfg: TrainConfig,
    resume: bool = False,
    stop_after: int | None = None,
    progress: bool = False,
    tensorboard: bool = False,
    progress_every: int | None = None,
    callbacks: list[Callback] | None = None,
    stop: Callable[[], bool] | None = None,
) -> TrainResult:
    """Train ``cfg.method`` on ``cfg.env_id``; ``stop_after`` stops (with a checkpoint) after that many
    updates in total, as an interruption would (for tests); ``stop``, asked before every update, stops the
    same way when it returns True (the CLI's Ctrl-C: ``TrainResult.stopped``). The run's logs and
    checkpoints are callbacks (s3formal.rl.callbacks): the CSV and JSONL logs, ``progress`` (a bar on a
    terminal, else a line every ``progress_every`` updates on stderr), ``tensorboard``
    (``out/tensorboard``; without the tensorboard package a :class:`ConfigError` says so before training
    starts), the checkpoints, then ``callbacks``."""
    run_dir = RunDir(cfg.out)
    logs = _logs(tensorboard, progress, progress_every)
    cfg, source = _resolve_run(cfg, run_dir, resume)
    checkpointer = Checkpointer(cfg.checkpoint_every)
    hooks = [*logs, checkpointer, *(callbacks or [])]
    spec = _load_compiled_spec(cfg.spec)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    random.seed(cfg.seed)
    np.random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    envs = make_vec_env(cfg.env_id, cfg.num_envs, cfg.env_kwargs)
    try:
        source, norm, collector, algo = _learner(cfg, spec, envs, source)
    except ConfigError:
        envs.close()
        raise
    tracker = EpisodeTracker(cfg.num_envs)
    assert cfg.num_steps is not None and cfg.lr is not None
    run = Progress(run_dir, cfg.num_updates, cfg.batch_size)
    run.state = lambda: {
        "config": cfg.to_dict(),
        "algorithm": algo.state_dict(),
        "norm": norm.state_dict(),
        "collector": collector.state_dict(),
        "tracker": tracker.state_dict(),
        "torch_rng": torch.get_rng_state(),
    }
    if resume:
        _restore(run, algo, norm, collector, tracker)
    else:
        meta: dict[str, Any] = {"config": cfg.to_dict(), "cost_source": source}
        meta["defaults"] = DEFAULTS_VERSION  # what a field left at None meant (TrainConfig.from_record)
        if cfg.spec is not None:  # the spec's text, so that a moved checkout is not a changed spec
            meta["spec_sha256"] = file_sha256(cfg.spec)
        mode = effective_lookahead(cfg, algo.action_space)
        if cfg.lookahead == "auto":  # the mode it ran ("project" on Box actions, else "off")
            meta["lookahead"] = mode
        if mode in ("model", "project"):  # the horizon it used (None in config: the env's)
            look = getattr(algo.filter, "filter", algo.filter)  # a CandidateFilter's ModelLookahead
            meta["lookahead_horizon"] = getattr(look, "horizon", None)
        run_dir.start({**meta, "env_seeds": collector.seeds, "torch_seed": cfg.seed})
    start = run.update
    spec_cost = SpecCost(source, cfg.constraint_scale)
    episodes: list[Row] = []
    stopped = False
    try:
        for h in hooks:
            h.on_start(run)
        while run.update < run.total and (stop_after is None or run.update < stop_after):
            if stop is not None and stop():
                stopped = True
                break
            if cfg.anneal_lr:
                algo.scale_lr(1.0 - run.update / run.total)
            rows, stats = _one_update(cfg, spec, algo, collector, tracker, spec_cost, run.global_step)
            rows = blank_missing(rows, source == "none", cfg.spec is None)
            episodes.extend(rows)
            run.update += 1
            run.global_step += cfg.batch_size
            for h in hooks:
                h.on_update(run, stats, rows)
        early = stopped or stop_after is not None
        if early and run.update < run.total and checkpointer.saved_at != run.update:
            checkpointer.save(run)
    finally:
        envs.close()
        for h in hooks:
            h.on_end(run)
    out = TrainResult(run_dir.path, run.update, run.global_step, episodes, algo, source, start, run.total)
    out.stopped = stopped
    return out


def _logs(tensorboard: bool, progress: bool, progress_every: int | None) -> list[Callback]:
    """The run's logging callbacks: the CSV and JSONL logs, TensorBoard's and the progress display."""
    logs: list[Callback] = [CsvLog(), JsonlLog()]
    if tensorboard:
        logs.append(TensorBoardLog())
    if progress:
        logs.append(ProgressLog(progress_every))
    return logs


def _learner(
    cfg: TrainConfig, spec: CompiledSpec, envs: Any, source: str | None
) -> tuple[str, RunningNorm, Collector, Algorithm]:
    """The run's cost source, observation normaliser, collector and algorithm (with its look-ahead filter)
    for ``envs``, after checking that the spec fits the env (a :class:`ConfigError` if not)."""
    if source is None:
        source = cost_source(cfg, env_reports_cost(cfg.env_id, cfg.env_kwargs, cfg.seed))
    obs_space, act_space = envs.single_observation_space, envs.single_action_space
    norm = RunningNorm(int(obs_space.shape[0]) if obs_space.shape else 0, enabled=cfg.norm_obs)
    collector = Collector(envs, cfg.seed, norm)
    _check_fit(cfg, spec, obs_space, collector)
    algo = build_algorithm(cfg, obs_space, act_space, spec)
    attach_filter(algo, list(envs.envs), norm)
    if algo.filter is not None:
        collector.track_motion()  # the filter extrapolates moving objects (motion.py)
    return source, norm, collector, algo


def _restore(
    run: Progress, algo: Algorithm, norm: RunningNorm, collector: Collector, tracker: EpisodeTracker
) -> None:
    """Load the run's last checkpoint into the learner and the loop, and cut the logs back to it."""
    state = run.run_dir.load_checkpoint()
    algo.load_state_dict(state["algorithm"])
    norm.load_state_dict(state["norm"])
    collector.load_state_dict(state["collector"])
    tracker.load_state_dict(state["tracker"])
    torch.set_rng_state(state["torch_rng"])
    run.update, run.global_step = int(state["update"]), int(state["global_step"])
    run.metric_rows, run.update_rows = int(state["metric_rows"]), int(state["update_rows"])
    run.run_dir.cut_back(run.metric_rows, run.update_rows)


def _one_update(
    cfg: TrainConfig,
    spec: CompiledSpec,
    algo: Algorithm,
    collector: Collector,
    tracker: EpisodeTracker,
    spec_cost: SpecCost,
    step0: int,
) -> tuple[list[Row], dict[str, float]]:
    """One rollout and the method's update on it: the episodes that ended, and the update's statistics."""
    assert cfg.num_steps is not None
    buf = collector.collect(algo.act, algo.to_env, cfg.num_steps)
    buf.layouts = stack_objects(spec, buf.objects)
    next_obs = buf.next_raw_obs.reshape(-1, buf.raw_obs.shape[-1])
    buf.next_holds = spec.holds(next_obs, buf.layouts).reshape(cfg.num_steps, cfg.num_envs)
    spec_cost.apply(buf, spec, next_obs)
    stats = algo.process_rollout(buf)
    algo.compute_advantages(buf)
    rows = tracker.update(buf, step0)
    mean_cost = float(np.mean([r[2] for r in rows])) if rows else None
    stats.update(algo.update(buf, mean_cost))
    stats.update(algo.filter_stats())
    return rows, stats


def load_policy(out: str | os.PathLike[str]) -> tuple[Algorithm, RunningNorm]:
    """The algorithm (networks) and observation normaliser of a run's last checkpoint."""
    run_dir = RunDir(out)
    if not run_dir.checkpoint.exists():
        raise S3FormalError(f"{run_dir.path} holds no checkpoint")
    state = run_dir.load_checkpoint()
    meta = run_dir.meta() if run_dir.config_json.is_file() else {}
    ran, defaults = meta.get("lookahead"), meta.get("defaults")
    config = state["config"]
    spec = meta.get("config", {}).get("spec")
    if isinstance(spec, str):  # config.json's path, relative to the run: valid wherever the run has moved
        config = {**config, "spec": spec}
    record = TrainConfig.from_record(config, ran=ran, defaults=defaults)
    cfg = resolve(record)
    import gymnasium as gym

    import s3formal.envs  # noqa: F401

    env = gym.make(cfg.env_id, **cfg.env_kwargs)
    algo = build_algorithm(cfg, env.observation_space, env.action_space, _load_compiled_spec(cfg.spec))
    env.close()
    algo.load_state_dict(state["algorithm"])
    norm = RunningNorm(int(env.observation_space.shape[0]), enabled=cfg.norm_obs)  # type: ignore[index]
    norm.load_state_dict(state["norm"])
    attach_filter(algo, [env], norm)  # the grid shield keeps the env's model, not the env
    return algo, norm
