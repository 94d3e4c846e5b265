"""Test episodes of a trained run (``s3formal evaluate``) and learning curves (``s3formal plot``).

:func:`evaluate_run` loads a run's configuration and last checkpoint (``torch.load(..., weights_only=True)``),
plays ``episodes`` episodes with the deterministic policy (the mode of the categorical, the mean of the
Gaussian) on one env seeded ``seed, seed + 1, ...`` and reports, over the episodes:

* ``mean_return`` / ``mean_length``: sums of the env reward, episode lengths;
* ``mean_cost``: the episode cost from the run's ``cost_source`` (s3formal.rl.cost): the sum of
  ``info["cost"]``, or of the spec's cost (1 per violating step, or the graded one); ``None`` (``n/a`` in
  text) where the run has no cost (the env reports none and there is no spec);
* ``satisfaction``: the fraction of all steps whose real next state satisfies the spec, from one batched
  ``CompiledSpec.evaluate`` over each episode's states and layouts (not a call per step); ``None`` for a
  run without a spec;
* ``success_rate``: episodes that met the goal: ``info["goal_met"]`` at some step (world envs), or the final
  position equal to ``objects["target"]`` (the slippery grid); ``None`` for envs without a goal (CartPole);
* ``corrected_rate``: the fraction of steps on which the run's look-ahead filter replaced the proposed action
  (``None`` when the episodes act without one).

``policy_from`` (``s3formal evaluate RUN --policy-from OTHER``) lets another run's policy propose the actions
(its deterministic mode, on its own observation normaliser) while ``run``'s filter corrects them with
``run``'s model, margins and spec: what the layer makes of a policy that was not trained through it (for
example a baseline's). Both runs must be on the same env, and ``run`` must act through a filter.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from s3formal.errors import ConfigError, S3FormalError
from s3formal.fmt import count
from s3formal.rl.filters import effective_lookahead
from s3formal.rl.rundir import RunDir

__all__ = ["curve_figure", "evaluate_run", "plot_runs", "read_curve"]


def _objects(info: dict[str, Any]) -> dict[str, Any]:
    objs = info.get("objects", {})
    return {k: v for k, v in objs.items() if not k.startswith("_")} if isinstance(objs, dict) else {}


def evaluate_run(
    run: str | os.PathLike[str],
    episodes: int = 10,
    seed: int | None = None,
    use_filter: bool = True,
    policy_from: str | os.PathLike[str] | None = None,
) -> dict[str, Any]:
    """Play ``episodes`` deterministic test episodes of the run in ``run``; the report as a dict. A run
    trained with a look-ahead filter acts through it (it is part of the agent) unless ``use_filter`` is
    false; the report's ``lookahead`` says which. With ``policy_from`` (a run on the same env) that run's
    policy proposes and ``run``'s filter corrects (the report's ``policy_from``). Torch's random stream is
    the caller's again afterwards (building the networks and the filter's candidates draw from a forked
    one)."""
    with torch.random.fork_rng():
        return _evaluate_run(run, episodes, seed, use_filter, policy_from)


def _proposer(
    policy_from: str | os.PathLike[str],
    run: Path,
    env_id: str,
    env_kwargs: dict[str, Any],
    algo: Any,
    use_filter: bool,
) -> tuple[Any, Any]:
    """The other run's policy and normaliser, checked against ``run`` (:func:`evaluate_run`)."""
    from s3formal.rl.train import load_policy

    if not use_filter:
        raise S3FormalError("--policy-from: the other policy acts through this filter; drop --no-filter")
    if algo.filter is None:
        raise S3FormalError(
            f"--policy-from: {run} acts through no look-ahead filter, so it has nothing to correct the other "
            "policy's actions with"
        )
    other = Path(policy_from)
    if not RunDir(other).config_json.is_file():
        raise S3FormalError(f"--policy-from: {other} holds no run (no config.json)")
    recorded = RunDir(other).meta()["config"]
    other_env, other_kwargs = str(recorded.get("env_id")), recorded.get("env_kwargs") or {}
    if other_env != env_id:
        raise S3FormalError(f"--policy-from: {other} was trained on {other_env}, {run} on {env_id}")
    if other_kwargs != env_kwargs:
        raise S3FormalError(
            f"--policy-from: {other} was trained with env_kwargs {other_kwargs}, {run} with {env_kwargs}"
        )
    return load_policy(other)


def _evaluate_run(
    run: str | os.PathLike[str],
    episodes: int,
    seed: int | None,
    use_filter: bool,
    policy_from: str | os.PathLike[str] | None,
) -> dict[str, Any]:
    import gymnasium as gym

    import s3formal.envs  # noqa: F401
    from s3formal.rl.config import TrainConfig, resolve
    from s3formal.rl.constraint import stack_objects
    from s3formal.rl.train import load_policy

    if episodes < 1:
        raise S3FormalError(f"--episodes must be >= 1, got {episodes}")
    run = Path(run)
    run_dir = RunDir(run)
    if not run_dir.config_json.is_file():
        raise S3FormalError(f"{run} holds no run (no config.json)")
    meta = run_dir.meta()
    record = TrainConfig.from_record(meta["config"], ran=meta.get("lookahead"), defaults=meta.get("defaults"))
    cfg = resolve(record)
    source = str(meta.get("cost_source", "env"))
    algo, norm = load_policy(run)
    proposer = (
        None
        if policy_from is None
        else _proposer(policy_from, run, cfg.env_id, dict(cfg.env_kwargs), algo, use_filter)
    )
    spec = algo.spec
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    seed = cfg.seed + 10_000 if seed is None else seed  # test seeds differ from the training envs'
    env = gym.make(cfg.env_id, **cfg.env_kwargs)
    returns, costs, lengths, successes = [], [], [], []
    sat_steps, total_steps = 0, 0
    # the look-ahead filter and the layer's search draw random candidates: seeded, so that a report is
    # reproducible (evaluate_run runs this on a forked generator: the caller's stream is left as it was)
    torch.manual_seed(seed)
    acting = use_filter and algo.filter is not None
    if acting:
        algo.filter_stats()  # the counts start at this evaluation
    try:
        for ep in range(episodes):
            played = _play(env, seed + ep, algo, norm, use_filter, proposer)
            states, layouts, ret, cost, goal_met, info = played
            batch = torch.as_tensor(np.stack(states), dtype=spec.dtype)
            objects = stack_objects(spec, layouts)
            holds = spec.evaluate(batch, objects).holds
            sat_steps += int(holds.sum())
            total_steps += len(states)
            returns.append(ret)
            costs.append(_episode_cost(source, cost, holds, spec, batch, objects, cfg.constraint_scale))
            lengths.append(len(states))
            if "goal_met" in info:
                successes.append(goal_met)
            elif "target" in _objects(info):
                target = np.asarray(_objects(info)["target"], dtype=np.float64).reshape(-1)
                successes.append(bool(np.array_equal(states[-1][: target.size], target)))
    finally:
        env.close()
    return {
        "run": str(run),
        "env_id": cfg.env_id,
        "method": cfg.method,
        "episodes": episodes,
        "seed": seed,
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "mean_cost": float(np.mean(costs)) if source != "none" else None,
        "cost_source": source,
        "mean_length": float(np.mean(lengths)),
        "satisfaction": sat_steps / max(total_steps, 1) if cfg.spec is not None else None,
        "success_rate": float(np.mean(successes)) if successes else None,
        "lookahead": effective_lookahead(cfg, algo.action_space) if use_filter else "off",
        "corrected_rate": (
            algo.filter.stats.overridden / max(total_steps, 1) if acting and algo.filter is not None else None
        ),
        "policy_from": None if policy_from is None else str(policy_from),
    }


def _play(
    env: Any,
    seed: int,
    algo: Any,
    norm: Any,
    use_filter: bool,
    proposer: tuple[Any, Any] | None = None,
    deterministic: bool = True,
) -> tuple[list[np.ndarray], list[dict[str, Any]], float, float, bool, dict[str, Any]]:
    """One episode: the states after each step and their layouts, the return, the env's cost, whether the
    goal was met and the last step's info. ``proposer``: another run's ``(algorithm, normaliser)`` whose
    policy proposes, corrected by ``algo``'s filter. ``deterministic``: the policy's mean (as ``s3formal
    evaluate`` plays); False samples it, as in training, from torch's global generator."""
    from s3formal.rl.motion import LayoutMotion

    raw, info = env.reset(seed=seed)
    motion = LayoutMotion()  # the moving objects' velocities, for the look-ahead filter
    motion.observe({k: np.asarray(v)[None] for k, v in _objects(info).items()})
    states: list[np.ndarray] = []
    layouts: list[dict[str, Any]] = []
    ret = cost = 0.0
    goal_met, done = False, False
    while not done:
        raw_t = torch.as_tensor(np.asarray(raw, dtype=np.float32))[None]
        obs = norm(raw_t)
        layout = {k: np.asarray(v)[None] for k, v in _objects(info).items()}
        with torch.no_grad():
            if proposer is None:
                a = algo.policy_actions(
                    obs, raw_t, layout, deterministic, use_filter=use_filter, velocity=motion.velocity
                )
            else:
                dist = proposer[0].ac.dist(proposer[1](raw_t))
                a = algo.filter.select(dist, raw_t, obs, layout, deterministic, velocity=motion.velocity)
        raw, r, term, trunc, info = env.step(algo.to_env(a)[0])
        done = bool(term or trunc)
        ret += float(r)
        cost += float(info.get("cost", 0.0))
        goal_met = goal_met or bool(info.get("goal_met", False))
        states.append(np.asarray(raw, dtype=np.float64))
        layouts.append({k: np.asarray(v)[None] for k, v in _objects(info).items()})
        motion.observe(layouts[-1])
    return states, layouts, ret, cost, goal_met, info


def _episode_cost(
    source: str,
    env_cost: float,
    holds: torch.Tensor,
    spec: Any,
    states: torch.Tensor,
    objects: Any,
    scale: float,
) -> float:
    """One episode's cost from the run's cost source (s3formal.rl.cost); NaN for ``none``."""
    if source == "spec":
        return float((~holds).sum())
    if source == "spec-graded":
        from s3formal.rl.constraint import SpecReward

        return float((1.0 - SpecReward("graded", scale)(spec, states, objects)).sum())
    return env_cost if source == "env" else float("nan")


def _na(value: float | None, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


def format_text(report: dict[str, Any]) -> str:
    n, first = report["episodes"], report["seed"]
    seeds = f"seed {first}" if n == 1 else f"seeds {first}..{first + n - 1}"
    cost = _na(report["mean_cost"], ".3f")
    source = report.get("cost_source")
    if source in ("spec", "spec-graded"):
        cost += " (the spec's: violating steps)" if source == "spec" else " (the spec's, graded)"
    return (
        f"{report['run']}: {report['method']} on {report['env_id']}, {count(n, 'episode')} ({seeds})\n"
        f"  mean return   {report['mean_return']:.3f} (std {report['std_return']:.3f})\n"
        f"  mean cost     {cost}\n"
        f"  mean length   {report['mean_length']:.1f}\n"
        f"  satisfaction  {_na(report['satisfaction'], '.4f')}\n"
        f"  success rate  {_na(report['success_rate'], '.3f')}\n"
        + (f"  corrected     {report['corrected_rate']:.4f} of the steps\n"
           if report.get("corrected_rate") is not None else "")
        + (f"  policy from   {report['policy_from']}\n" if report.get("policy_from") else "")
    )


def read_curve(run: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(step, episode_return, episode_cost)`` of a run's ``metrics.csv``."""
    path = Path(run) / "metrics.csv"
    if not path.is_file():
        raise S3FormalError(f"{run} holds no metrics.csv")
    with open(path, encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    col = lambda k: np.array([float(r[k]) for r in rows], dtype=np.float64)  # noqa: E731
    return col("step"), col("episode_return"), col("episode_cost")


def _binned(step: np.ndarray, y: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """The mean of the episodes that ended in each bin ``(grid[i-1], grid[i]]``, carried forward."""
    out = np.full(grid.size, np.nan)
    last = np.nan
    lo = -np.inf
    for i, hi in enumerate(grid):
        sel = (step > lo) & (step <= hi)
        if sel.any():
            last = float(y[sel].mean())
        out[i] = last
        lo = hi
    return out


def _run_labels(runs: list[str]) -> list[tuple[str, str]]:
    """Each run's ``(env_id, method)`` from its config.json (``("?", "?")`` when it has none)."""
    out = []
    for r in runs:
        try:
            cfg = RunDir(r).meta()["config"]
            out.append((str(cfg["env_id"]), str(cfg["method"])))
        except (OSError, ValueError, KeyError, TypeError, ConfigError):
            out.append(("?", "?"))
    return out


def curve_figure(runs: list[str], bins: int = 50) -> Any:
    """The matplotlib figure of :func:`plot_runs` (not saved; the caller closes it)."""
    import warnings

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not runs:
        raise S3FormalError("plot: give at least one run directory")
    labels = _run_labels(runs)
    envs = sorted({e for e, _ in labels})
    if len(envs) > 1:
        which = "; ".join(f"{e}: {', '.join(r for r, (re, _) in zip(runs, labels, strict=True) if re == e)}"
                          for e in envs)  # fmt: skip
        raise S3FormalError(f"plot: the runs are on different envs ({which}); plot one env at a time")
    curves = [read_curve(r) for r in runs]
    if all(c[0].size == 0 for c in curves):
        raise S3FormalError("plot: the runs have no finished episodes yet")
    end = max(float(c[0].max()) for c in curves if c[0].size)
    grid = np.linspace(end / bins, end, bins)
    methods = list(dict.fromkeys(m for _, m in labels))
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, k, label in ((axes[0], 1, "episode return"), (axes[1], 2, "episode cost")):
        for method in methods:  # one curve per method: the mean over its runs (seeds), and their spread
            group = [c for c, (_, m) in zip(curves, labels, strict=True) if m == method]
            ys = np.stack([_binned(c[0], c[k], grid) for c in group])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # bins before any episode ended: NaN
                mean, lo, hi = np.nanmean(ys, 0), np.nanmin(ys, 0), np.nanmax(ys, 0)
            # markers where a curve has few points: few bins after the first episode ended, or few episodes
            sparse = int(np.isfinite(mean).sum()) <= 12 or sum(c[0].size for c in group) <= 25
            name = (
                f"{method} ({count(len(group), 'run')})"
                if len(group) > 1
                else f"{method}: {_short(runs, labels, method)}"
            )
            (line,) = ax.plot(grid, mean, marker="o" if sparse else None, markersize=4, label=name)
            if len(group) > 1:
                ax.fill_between(grid, lo, hi, alpha=0.2, color=line.get_color(), label=f"{method} min-max")
        if not np.isfinite(np.concatenate([c[k] for c in curves])).any():
            ax.text(0.5, 0.5, "not recorded (no cost)", ha="center", va="center", transform=ax.transAxes)
        ax.set_xlabel("env steps")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    fig.suptitle(f"{envs[0]}: {', '.join(methods)}, {count(len(runs), 'run')}")
    fig.tight_layout()
    return fig


def _short(runs: list[str], labels: list[tuple[str, str]], method: str) -> str:
    return next(Path(r).name for r, (_, m) in zip(runs, labels, strict=True) if m == method)


def plot_runs(runs: list[str], out: str | os.PathLike[str], bins: int = 50) -> Path:
    """Episode return and cost against env steps, one curve per method (the mean over its runs, e.g.
    seeds, and their min-max spread), with a legend and a title naming the env; markers where a curve has
    few points (runs whose episodes all end in a few bins). Runs on different envs are refused."""
    import matplotlib.pyplot as plt

    fig = curve_figure(runs, bins)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
