"""``s3formal experiment CONFIG --status``: where a sweep stands, read from its folder. It runs, clears and
writes nothing: a sweep in progress in another process may be looked at while it runs.

Each trial of the selection (``--methods``, ``--envs``, as for a run) is in one of these states:

* ``done``: its ``trial.json`` says ``"ok"`` (the run skips it);
* ``failed``: its ``trial.json`` records an error (the run tries it again);
* ``resumable``: a checkpoint and a ``config.json``, the run resumes from the checkpoint's step;
* ``restarts``: logs without a checkpoint to resume from (the run starts it again from scratch);
* ``not started``.

A trial recorded with another configuration than the experiment gives now is marked stale, with the fields
(:func:`~s3formal.experiments.runner.stale_fields`): the run refuses it without ``--rerun-changed``.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from s3formal.experiments.config import ExperimentConfig, load_experiment
from s3formal.experiments.runner import TRIAL_FILE, select_jobs, stale_fields
from s3formal.fmt import count
from s3formal.rl.rundir import RunDir

__all__ = ["STATES", "TrialStatus", "format_status", "sweep_status"]

STATES = ("done", "failed", "resumable", "restarts", "not started")


@dataclass(frozen=True)
class TrialStatus:
    """One trial's state (one of :data:`STATES`), the steps it runs to, a resumable trial's checkpoint step
    (None: unreadable), a finished one's test return and satisfaction, and the fields it is stale in
    (empty: not stale)."""

    key: str
    state: str
    steps: int
    step: int | None = None
    test_return: float | None = None
    satisfaction: float | None = None
    stale: tuple[str, ...] = ()


def sweep_status(
    config: ExperimentConfig | str | os.PathLike[str],
    scale: str = "smoke",
    out_dir: str | os.PathLike[str] | None = None,
    methods: Sequence[str] | None = None,
    envs: Sequence[str] | None = None,
) -> tuple[Path, list[TrialStatus]]:
    """The sweep folder (as :func:`~s3formal.experiments.runner.run_experiment` chooses it) and the state
    of each selected trial, in the sweep's order."""
    cfg = config if isinstance(config, ExperimentConfig) else load_experiment(config)
    out, jobs = select_jobs(cfg, scale, out_dir, methods, envs)
    return out, [_status(j) for j in jobs]


def _status(job: dict[str, Any]) -> TrialStatus:
    run = RunDir(job["dir"])
    stale = tuple(stale_fields(job))
    record = _read_json(Path(job["dir"]) / TRIAL_FILE)
    key, steps = job["key"], job["steps"]
    if record is not None and record.get("status") == "ok":
        metrics = record.get("metrics") or {}
        ret, sat = metrics.get("mean_return"), metrics.get("satisfaction")
        return TrialStatus(
            key, "done", steps, test_return=_number(ret), satisfaction=_number(sat), stale=stale
        )
    if record is not None and record.get("status") is not None:
        return TrialStatus(key, "failed", steps, stale=stale)
    if run.can_resume():
        return TrialStatus(key, "resumable", steps, step=_checkpoint_step(run), stale=stale)
    return TrialStatus(key, "restarts" if run.has_run() else "not started", steps, stale=stale)


def _number(v: object) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _checkpoint_step(run: RunDir) -> int | None:
    """The env steps the checkpoint holds (None where it cannot be read, e.g. while it is being replaced)."""
    try:
        return int(run.load_checkpoint()["global_step"])
    except Exception:  # noqa: BLE001 -- a checkpoint unreadable now is reported as such, not raised
        return None


def format_status(out: Path, rows: list[TrialStatus]) -> str:
    """A summary line, then one line per trial: key, state, steps and staleness."""
    tally = Counter(r.state for r in rows)
    parts = [f"{tally[s]} {s}" for s in STATES if tally[s]]
    stale = sum(1 for r in rows if r.stale)
    if stale:
        parts.append(f"{stale} stale")
    lines = [f"{out}: {count(len(rows), 'trial')}: {', '.join(parts) or 'none selected'}"]
    width = max((len(r.key) for r in rows), default=0)
    for r in rows:
        where = ""
        if r.state == "done" and r.test_return is not None and r.satisfaction is not None:
            where = f" (test return {r.test_return:.2f}, satisfaction {r.satisfaction:.3f})"
        elif r.state == "resumable":
            at = "an unreadable checkpoint" if r.step is None else f"{r.step:,} of {r.steps:,} steps"
            where = f" (at {at})"
        stale_note = f"; stale in {', '.join(r.stale)}" if r.stale else ""
        lines.append(f"  {r.key:<{width}}  {r.state}{where}{stale_note}")
    return "\n".join(lines)
