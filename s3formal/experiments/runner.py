"""Run a sweep: every trial (method x env x seed) trains, then evaluates; local processes or Ray.

Layout of ``out_dir``::

    experiment.json                      the validated configuration, the scale and the trial list
    trials/<method>__<env>__s<seed>/     one run directory per trial (config.json, metrics.csv, checkpoint.pt)
        trial.json                       status ("ok" or "error"), evaluation metrics, wall time
    values/                              kind = "values": the value-function figures and their trial.json

Resuming: a trial whose ``trial.json`` says ``"status": "ok"`` is skipped; a trial with a checkpoint is
continued from it (``train(..., resume=True)``, exact); a trial that wrote logs but no checkpoint yet is
started again from scratch. A trial whose recorded ``config.json`` differs from the configuration the
experiment gives it now (a changed ``steps``, ``[train]`` field, ...) is stale: the sweep refuses to run,
naming the trials and the fields, unless ``rerun_changed`` (``--rerun-changed``) is given, which deletes the
stale trials' files and runs them again from scratch. Every ``trial.json`` is written atomically
(temporary file + ``os.replace``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from s3formal.errors import ConfigError
from s3formal.experiments.config import ExperimentConfig, Trial, load_experiment
from s3formal.fmt import count
from s3formal.jsonio import encode
from s3formal.rl.rundir import RunDir, file_sha256, portable_path

__all__ = [
    "BACKENDS",
    "TRIAL_FILE",
    "pending_trials",
    "run_experiment",
    "run_trial",
    "select_jobs",
    "stale_fields",
    "write_json_atomic",
]

BACKENDS = ("local", "ray")
TRIAL_FILE = "trial.json"
_RUN_FILES = ("config.json", "metrics.csv", "updates.jsonl", "checkpoint.pt")


def write_json_atomic(obj: Any, path: Path) -> None:
    """Write ``obj`` as JSON to ``path`` through a temporary file in the same folder and ``os.replace``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(obj, f, indent=2, allow_nan=True)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _read_status(path: Path) -> str | None:
    try:
        return str(json.loads(path.read_text(encoding="utf-8")).get("status"))
    except (OSError, ValueError, AttributeError):
        return None


def _training_summary(run: Path) -> dict[str, Any]:
    from s3formal.rl.evaluate import read_curve

    step, ret, cost = read_curve(run)
    return {
        "episodes": int(step.size),
        "steps": int(step.max()) if step.size else 0,
        "cumulative_cost": float(cost.sum()),
        "episodes_with_cost": int((cost > 0).sum()),
    }


def run_trial(job: dict[str, Any]) -> dict[str, Any]:
    """Train and evaluate one trial (``job``: trial fields and its run directory); return trial.json's
    content, also written there. Runs in a worker process (local pool or Ray): plain data in and out."""
    start = time.perf_counter()
    if job.get("cwd") and os.path.abspath(job["cwd"]) != os.getcwd():
        os.chdir(job["cwd"])  # a Ray worker starts elsewhere; the sweep's relative paths are the driver's
    run = Path(job["dir"])
    record: dict[str, Any] = {k: job[k] for k in ("key", "method", "env", "seed", "agent", "setting")}
    record.update(method_id=job["config"]["method"], env_id=job["config"]["env_id"], steps=job["steps"])
    try:
        if job.get("kind") == "values":
            record.update(status="ok", metrics=_values_figures(job, run))
        else:
            import torch

            from s3formal.rl.config import TrainConfig
            from s3formal.rl.evaluate import evaluate_run
            from s3formal.rl.train import CHECKPOINT, train

            torch.set_num_threads(max(1, int(job["config"].get("threads", 1)) or 1))
            cfg = TrainConfig.from_dict({**job["config"], "out": str(run)})
            resume = (run / CHECKPOINT).exists() and (run / "config.json").exists()
            if not resume:  # logs without a checkpoint: interrupted before the first one; start over
                for name in _RUN_FILES:
                    (run / name).unlink(missing_ok=True)
            train(cfg, resume=resume)
            record["resumed"] = resume
            record["training"] = _training_summary(run)
            record["metrics"] = evaluate_run(run, episodes=int(job["episodes"]), seed=None)
            if record["metrics"]["lookahead"] != "off":  # the same test episodes without the filter
                record["metrics_no_filter"] = evaluate_run(
                    run, episodes=int(job["episodes"]), seed=None, use_filter=False
                )
            record["status"] = "ok"
    except Exception as err:  # recorded, so the sweep goes on; the trial is retried on the next run
        record.update(status="error", error=f"{type(err).__name__}: {err}", traceback=traceback.format_exc())
    record["wall_time_s"] = time.perf_counter() - start
    write_json_atomic(record, run / TRIAL_FILE)
    return record


def _values_figures(job: dict[str, Any], run: Path) -> dict[str, Any]:
    from s3formal.envs.classic.plot_values import plot_value_functions

    v = job["values"]
    run.mkdir(parents=True, exist_ok=True)
    out: dict[str, Any] = {"figures": []}
    for lb in v["lb"]:
        path = run / f"values_lb{lb:g}.png"
        free, constrained = plot_value_functions(
            path, layout=v["layout"], lb=lb, gamma=v["gamma"], p_intended=v["p_intended"]
        )
        out["figures"].append(
            {
                "lb": lb,
                "path": str(path),
                "max_value_unconstrained": float(free.values.max()),
                "max_value_constrained": float(constrained.values.max()),
            }
        )
    return out


def _jobs(cfg: ExperimentConfig, scale: str, out_dir: Path) -> list[dict[str, Any]]:
    if cfg.kind == "values":
        assert cfg.values is not None
        return [
            {
                "key": "values",
                "kind": "values",
                "method": "value-iteration",
                "env": "SlipperyGrid",
                "seed": 0,
                "agent": None,
                "setting": None,
                "steps": 0,
                "config": {"method": "value-iteration", "env_id": "s3formal/SlipperyGrid-v0"},
                "values": {
                    "layout": cfg.values.layout,
                    "lb": list(cfg.values.lb),
                    "gamma": cfg.values.gamma,
                    "p_intended": cfg.values.p_intended,
                },
                "dir": str(out_dir / "values"),
            }
        ]
    return [_job(t, out_dir, cfg.scale(scale).steps) for t in cfg.trials(scale)]


def _job(t: Trial, out_dir: Path, steps: int) -> dict[str, Any]:
    return {
        "key": t.key,
        "kind": "train",
        "method": t.method,
        "env": t.env,
        "seed": t.seed,
        "agent": t.agent,
        "setting": t.setting,
        "steps": steps,
        "episodes": t.eval_episodes,
        "config": t.config,
        "dir": str(out_dir / "trials" / t.key),
        "cwd": os.getcwd(),  # a relative --out names a folder below it, also for a Ray worker
    }


def pending_trials(jobs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The jobs without a finished (``"status": "ok"``) trial.json."""
    return [j for j in jobs if _read_status(Path(j["dir"]) / TRIAL_FILE) != "ok"]


def stale_fields(job: dict[str, Any]) -> list[str]:
    """The configuration fields in which a trial's recorded ``config.json`` differs from ``job``'s resolved
    configuration (empty for a trial not yet started, and for ``kind = "values"``). A field the record
    lacks (added to TrainConfig since) counts only when it is now set away from its default; a field that
    does not act in the configuration (:func:`~s3formal.rl.config.inert_fields`) does not count. The record
    is read in today's fields (``TrainConfig.from_record``): a layer trial recorded before the seventh
    defaults reads ``correction_imitation = 0`` (and ``intervention_cost = true`` where it counted the
    corrections), which today's unset defaults (1 and off) are not, unless ``lookahead = "auto"`` ran no
    filter (``Discrete`` actions, recorded in config.json), where no look-ahead setting acts. A trial that
    recorded its spec's digest is stale in ``spec`` when the spec's text changed, not when its file moved
    with the checkout."""
    run_dir = RunDir(job["dir"])
    if job.get("kind") != "train" or not run_dir.config_json.is_file():
        return []
    from s3formal.rl.config import TrainConfig, inert_fields, resolve, same_meaning

    try:
        meta = run_dir.meta()
        raw = meta["config"]
        # in today's fields: a run recorded before a setting reads what it ran (from_record), so that a
        # setting whose unset default changed what it does (correction_imitation) makes the trial stale
        ran = meta.get("lookahead")  # the mode "auto" ran
        record = TrainConfig.from_record(raw, ran=ran, defaults=meta.get("defaults"))
        recorded = same_meaning({**record.to_dict(), "out": raw.get("out")})
    except (ValueError, KeyError, TypeError, AttributeError, ConfigError):
        return ["config.json (unreadable)"]

    cfg = resolve(TrainConfig.from_dict({**job["config"], "out": job["dir"]}))
    now = same_meaning(cfg.to_dict())
    # a field added to TrainConfig after the trial ran reads its default (from_record), so it is a change
    # only when set away from it; a field that does not act in this configuration is none either
    inert = inert_fields(cfg)
    if cfg.lookahead == "auto" and ran == "off":  # auto ran no filter (Discrete actions)
        inert = inert_fields(dataclasses.replace(cfg, lookahead="off"))
    for rec in (now, recorded):  # the same file or folder, named relative to the working directory or not
        for key in ("out", "spec"):
            if isinstance(rec.get(key), str):
                rec[key] = os.path.abspath(rec[key])
    stale = {k for k in now.keys() | recorded.keys() if now.get(k) != recorded.get(k) and k not in inert}
    digest = meta.get("spec_sha256")  # recorded since: the spec's text decides, not where its file lies
    if isinstance(digest, str) and isinstance(now.get("spec"), str):
        stale.discard("spec")
        if not os.path.isfile(now["spec"]) or file_sha256(now["spec"]) != digest:
            stale.add("spec (its text)")
    return sorted(stale)


def _refuse_or_clear_stale(jobs: list[dict[str, Any]], rerun_changed: bool) -> None:
    """Refuse (a :class:`ConfigError` naming trials and fields) or delete the stale trials' files."""
    stale = [(j, fields) for j in jobs if (fields := stale_fields(j))]
    if not stale:
        return
    if rerun_changed:
        for j, _ in stale:
            for name in (*_RUN_FILES, TRIAL_FILE):
                (Path(j["dir"]) / name).unlink(missing_ok=True)
        return
    shown = "; ".join(f"{j['key']}: {', '.join(fields)}" for j, fields in stale[:3])
    more = f"; and {count(len(stale) - 3, 'more trial')}" if len(stale) > 3 else ""
    raise ConfigError(
        f"out: {count(len(stale), 'trial')} in {Path(stale[0][0]['dir']).parent.parent} ran with another "
        f"configuration than the experiment gives now ({shown}{more}); pass --rerun-changed to run "
        "them again from scratch, or choose another --out"
    )


def _check_experiment_json(out_dir: Path, meta: dict[str, Any]) -> None:
    """Refuse to mix two different sweeps (or scales) in one folder."""
    path = out_dir / "experiment.json"
    if not path.exists():
        return
    try:
        old = json.loads(path.read_text(encoding="utf-8"))
    except ValueError:
        return
    for k in ("name", "scale"):
        if old.get(k) != meta[k]:
            raise ConfigError(
                f"out: {out_dir} holds the sweep {old.get('name')!r} at scale {old.get('scale')!r}; "
                f"choose another folder for {meta['name']!r} at scale {meta['scale']!r}"
            )


def run_experiment(
    config: ExperimentConfig | str | os.PathLike[str],
    scale: str = "smoke",
    backend: str = "local",
    out_dir: str | os.PathLike[str] | None = None,
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    rerun_changed: bool = False,
    methods: Sequence[str] | None = None,
    envs: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Run (or resume) the sweep of ``config`` at ``scale`` into ``out_dir`` (``runs/<name>-<scale>``).

    ``methods``: run only these rows (the names in the config's ``methods``; an unknown name is refused);
    the others are neither run nor cleared, so a sweep may be run a few rows at a time into one folder.
    ``envs``: likewise, run only these envs (the trial keys' env names, e.g. ``ConstrainedCartPole``).

    ``backend="local"``: a spawn-context ``ProcessPoolExecutor`` of ``workers`` processes (default
    ``min(2, cpu count)``). ``backend="ray"``: Ray remote functions, on the cluster at ``address`` or on a
    local instance with ``workers`` (default 2) CPUs; the trial folders must be on a file system the Ray
    workers share with this process. Trials recorded with another configuration are refused, or with
    ``rerun_changed`` run again from scratch (see the module docstring). Returns a summary: trials total
    / skipped / ok / error."""
    cfg = config if isinstance(config, ExperimentConfig) else load_experiment(config)
    if backend not in BACKENDS:
        raise ConfigError(f"backend: must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ConfigError(f"workers: must be an integer >= 1, got {workers!r}")
    out, every, jobs = _sweep_jobs(cfg, scale, out_dir, methods, envs)
    experiment = cfg.to_dict()
    for env in experiment.get("envs", []):  # relative to the sweep's folder where they share one
        if isinstance(env.get("spec"), str):
            env["spec"] = portable_path(env["spec"], out)
    meta = {"name": cfg.name, "scale": scale, "experiment": experiment, "trials": [j["key"] for j in every]}
    _refuse_or_clear_stale(jobs, rerun_changed)
    todo = pending_trials(jobs)
    run_fn = _ray_runner(address, workers) if backend == "ray" else _local_runner(workers)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(encode(meta), out / "experiment.json")  # standard JSON: inf as "inf"
    counts = {"ok": 0, "error": 0}
    with _trial_progress(len(jobs), len(jobs) - len(todo), progress) as advance:
        for rec in run_fn(todo):
            counts["ok" if rec["status"] == "ok" else "error"] += 1
            advance(rec)
    return {"out": str(out), "total": len(jobs), "skipped": len(jobs) - len(todo), **counts}


def select_jobs(
    cfg: ExperimentConfig,
    scale: str,
    out_dir: str | os.PathLike[str] | None = None,
    methods: Sequence[str] | None = None,
    envs: Sequence[str] | None = None,
) -> tuple[Path, list[dict[str, Any]]]:
    """The sweep folder (``out_dir``, default ``runs/<name>-<scale>``) and the trials of ``cfg`` at
    ``scale`` that ``methods`` and ``envs`` select (None: all), as :func:`run_experiment` runs them. A
    folder holding another sweep or scale, an unknown scale, row or env is refused."""
    out, _, jobs = _sweep_jobs(cfg, scale, out_dir, methods, envs)
    return out, jobs


def _sweep_jobs(
    cfg: ExperimentConfig,
    scale: str,
    out_dir: str | os.PathLike[str] | None,
    methods: Sequence[str] | None,
    envs: Sequence[str] | None,
) -> tuple[Path, list[dict[str, Any]], list[dict[str, Any]]]:
    """:func:`select_jobs`, with every trial of the sweep besides the selected ones."""
    if cfg.kind == "train":
        cfg.scale(scale)  # the scale must exist
    out = Path(out_dir) if out_dir is not None else Path("runs") / f"{cfg.name}-{scale}"
    every = _jobs(cfg, scale, out)
    _check_experiment_json(out, {"name": cfg.name, "scale": scale})
    jobs = every
    if methods is not None:
        jobs = _only(jobs, "method", "methods", [m.name for m in cfg.methods], methods, cfg.name)
    if envs is not None:
        jobs = _only(jobs, "env", "envs", [e.name for e in cfg.envs], envs, cfg.name)
    return out, every, jobs


def _only(
    jobs: list[dict[str, Any]], key: str, field: str, names: list[str], given: Sequence[str], sweep: str
) -> list[dict[str, Any]]:
    """The jobs whose ``key`` ("method" or "env") is one of ``given``; an unknown name is refused."""
    unknown = [m for m in given if m not in names]
    if unknown or not given:
        what = "rows" if field == "methods" else "envs"
        raise ConfigError(
            f"{field}: {', '.join(map(repr, unknown)) or 'none given'}: the {what} of {sweep!r} are "
            f"{', '.join(names)}"
        )
    return [j for j in jobs if j[key] in set(given)]


Runner = Callable[[list[dict[str, Any]]], Iterator[dict[str, Any]]]


def _local_runner(workers: int | None) -> Runner:
    def run(todo: list[dict[str, Any]]) -> Iterator[dict[str, Any]]:
        if not todo:
            return
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        n = workers if workers is not None else min(2, os.cpu_count() or 1)
        ctx = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(max_workers=min(n, len(todo)), mp_context=ctx)
        try:
            futures = [pool.submit(run_trial, j) for j in todo]
            for fut in as_completed(futures):
                yield fut.result()
        except BaseException:
            # interrupted (Ctrl-C, SIGTERM, an error): stop the trials in flight now rather than let them
            # run on as orphans writing to the sweep; each resumes from its last atomic checkpoint
            for proc in list(getattr(pool, "_processes", {}).values()):  # the executor's own (private)
                proc.terminate()
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown()

    return run


def _ray_runner(address: str | None, workers: int | None) -> Runner:
    try:
        import ray
    except ImportError:
        raise ConfigError(
            "backend: the ray backend needs Ray; install it with pip install 's3formal[ray]'"
        ) from None

    def run(todo: list[dict[str, Any]]) -> Iterator[dict[str, Any]]:
        if not todo:
            return
        started = False
        if not ray.is_initialized():
            if address is not None:
                ray.init(address=address)
            else:
                ray.init(num_cpus=workers or 2, include_dashboard=False, log_to_driver=False)
            started = True
        try:
            remote = ray.remote(num_cpus=1)(run_trial)
            pending = [remote.remote(j) for j in todo]
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    yield ray.get(ref)
        finally:
            if started:
                ray.shutdown()

    return run


class _trial_progress:  # noqa: N801  (a context manager used like a function)
    """The sweep's progress on stderr: a rich bar on a terminal; elsewhere (a file, a pipe, a CI log) one
    plain line per finished trial, flushed at once; nothing when ``enabled`` is false."""

    def __init__(self, total: int, done: int, enabled: bool, tty: bool | None = None) -> None:
        self.total, self.done, self.enabled = total, done, enabled
        self.tty = sys.stderr.isatty() if tty is None else tty
        self.bar: Any = None

    def __enter__(self) -> Callable[[dict[str, Any]], None]:
        if self.enabled and self.tty:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self.bar = Progress(
                TextColumn("[bold]sweep"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("trials  {task.fields[info]}"),
                TimeElapsedColumn(),
                console=Console(stderr=True),
            )
            self.task = self.bar.add_task("sweep", total=self.total, completed=self.done, info="")
            self.bar.start()
        elif self.enabled and self.done:
            print(f"sweep: {self.done}/{self.total} trials already done", file=sys.stderr, flush=True)
        return self.advance

    def advance(self, rec: dict[str, Any]) -> None:
        if not self.enabled:
            return
        self.done += 1
        m = rec.get("metrics") or {}
        ret = m.get("mean_return")
        info = f"{rec['key']}: {rec['status']}"
        if isinstance(ret, float) and math.isfinite(ret):
            sat = m.get("satisfaction")
            info += f" (return {ret:.2f}" + (f", satisfaction {sat:.3f})" if isinstance(sat, float) else ")")
        if self.bar is None:
            wall = rec.get("wall_time_s")
            took = f" in {wall:.1f} s" if isinstance(wall, float) else ""
            print(f"sweep: [{self.done}/{self.total}] {info}{took}", file=sys.stderr, flush=True)
            if rec["status"] != "ok":
                print(f"sweep: trial {rec['key']} failed: {rec.get('error')}", file=sys.stderr, flush=True)
            return
        self.bar.update(self.task, advance=1, info=info)
        if rec["status"] != "ok":
            self.bar.console.print(f"[red]trial {rec['key']} failed: {rec.get('error')}")

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.stop()
