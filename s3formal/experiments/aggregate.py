"""Tables and plots of a finished (or partly finished) sweep, in the paper's format.

Per trial (``trials/*/trial.json`` with ``"status": "ok"``) the evaluation gives the mean return, the mean
episode cost and the constraint satisfaction (fraction of test steps satisfying the spec), and the training
log ``metrics.csv`` gives the cumulative training violations (the sum of ``episode_cost`` over every
training episode). Then:

* **normalised return** of a trial = its return / the baseline method's (unconstrained PPO's) return on the
  same env, averaged over the baseline's seeds; undefined (NaN, left out of means) where that mean is 0 or
  the baseline has no finished trial on the env, and where it is negative (the baseline learned nothing);
* **per method**: for each seed, the mean over the envs; then the mean and the (population, ``ddof=0``)
  standard deviation of those per-seed values across seeds;
* **per agent** (Point, Car, Doggo x static, static+moving): the same, over the envs of that cell.

Everything is written into ``SWEEP/report/``: ``main_table.md`` / ``.csv``, ``per_agent.md`` / ``.csv``,
``per_env.md`` / ``.csv`` (each method on each env: return, normalised return, satisfaction, training
violations, means over the seeds), ``summary.png`` (the main table's three columns as bars),
``curves_<env>.png`` (return and cumulative violations during training, mean +- std across seeds).
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from s3formal.errors import S3FormalError
from s3formal.fmt import count, number

__all__ = [
    "PAPER_REFERENCE",
    "TrialResult",
    "aggregate",
    "load_trials",
    "method_table",
    "normalised_coverage",
    "normalised_returns",
    "per_agent_table",
    "to_markdown",
]

# The paper's main-table numbers (normalised return, constraint satisfaction), for side-by-side reading.
PAPER_REFERENCE: dict[str, tuple[float, float]] = {
    "system3": (0.75, 0.95),
    "ppo-lag": (0.15, 0.83),
    "trpo-lag": (0.61, 0.83),
}
SETTINGS = ("static", "static+moving")
_METRICS = ("normalised_return", "return", "satisfaction", "cost", "training_violations")


@dataclass(frozen=True)
class TrialResult:
    key: str
    method: str
    env: str
    seed: int
    mean_return: float
    satisfaction: float
    mean_cost: float
    training_violations: float
    dir: Path
    agent: str | None = None
    setting: str | None = None
    method_id: str | None = None
    variant: str | None = None  # "no filter": the same trial evaluated without its look-ahead filter


NO_FILTER = " (no filter)"


def _cumulative_cost(run: Path) -> float:
    path = run / "metrics.csv"
    if not path.is_file():
        return math.nan
    with open(path, encoding="utf-8") as f:
        return float(sum(float(r["episode_cost"]) for r in csv.DictReader(f)))


def _float(v: Any) -> float:
    return math.nan if v is None else float(v)


def load_trials(sweep: str | os.PathLike[str]) -> list[TrialResult]:
    """The finished trials of the sweep folder (those whose trial.json has ``"status": "ok"``)."""
    root = Path(sweep) / "trials"
    if not root.is_dir():
        raise S3FormalError(f"{sweep} holds no sweep (no trials/ folder)")
    out: list[TrialResult] = []
    for path in sorted(root.glob(f"*/{'trial.json'}")):
        try:
            rec = json.loads(path.read_text(encoding="utf-8"))
        except ValueError:
            continue
        if rec.get("status") != "ok" or "metrics" not in rec:
            continue
        violations = _cumulative_cost(path.parent)
        for suffix, m in (("", rec["metrics"]), (NO_FILTER, rec.get("metrics_no_filter"))):
            if m is None:
                continue  # metrics_no_filter: only trials trained with a look-ahead filter have it
            out.append(
                TrialResult(
                    key=rec["key"] + ("__nofilter" if suffix else ""),
                    method=rec["method"] + suffix,
                    env=rec["env"],
                    seed=int(rec["seed"]),
                    mean_return=float(m["mean_return"]),
                    satisfaction=_float(m.get("satisfaction")),
                    mean_cost=_float(m.get("mean_cost")),  # None: the run has no cost
                    training_violations=violations,
                    dir=path.parent,
                    agent=rec.get("agent"),
                    setting=rec.get("setting"),
                    method_id=rec.get("method_id"),
                    variant="no filter" if suffix else None,
                )
            )
    return sorted(out, key=_order_key(Path(sweep)))


def _order_key(sweep: Path) -> Any:
    """Sort trials as the experiment lists its methods and envs (each method's "no filter" row after it),
    then by seed; names the experiment does not list come after, alphabetically."""
    methods: list[str] = []
    envs: list[str] = []
    try:
        exp = json.loads((sweep / "experiment.json").read_text(encoding="utf-8"))["experiment"]
        methods = [m["name"] for m in exp.get("methods", [])]
        envs = [e["name"] for e in exp.get("envs", [])]
    except (OSError, ValueError, KeyError, TypeError):
        pass

    def key(t: TrialResult) -> tuple[Any, ...]:
        base = t.method.removesuffix(NO_FILTER)
        mi = methods.index(base) if base in methods else len(methods)
        ei = envs.index(t.env) if t.env in envs else len(envs)
        return (mi, base, t.variant is not None, ei, t.env, t.seed)

    return key


def _baseline_name(sweep: Path, trials: list[TrialResult]) -> str | None:
    path = sweep / "experiment.json"
    if path.is_file():
        try:
            return json.loads(path.read_text(encoding="utf-8"))["experiment"].get("baseline")
        except (ValueError, KeyError, TypeError):
            pass
    return "ppo" if any(t.method == "ppo" for t in trials) else None


def normalised_returns(trials: list[TrialResult], baseline: str | None) -> dict[str, float]:
    """Each trial's return / the mean return of ``baseline`` on the same env; NaN where undefined: no
    finished baseline trial on the env, or a baseline mean return <= 0 (the baseline learned nothing there,
    and a ratio to a non-positive return flips or explodes)."""
    base = _baseline_means(trials, baseline)
    out: dict[str, float] = {}
    for t in trials:
        b = base.get(t.env, math.nan)
        out[t.key] = t.mean_return / b if math.isfinite(b) and b > 1e-12 else math.nan
    return out


def _baseline_means(trials: list[TrialResult], baseline: str | None) -> dict[str, float]:
    """The baseline's mean return per env (only envs where it has a finished trial)."""
    base: dict[str, list[float]] = defaultdict(list)
    for t in trials:
        if t.method == baseline:
            base[t.env].append(t.mean_return)
    return {env: float(np.mean(v)) for env, v in base.items()}


def normalised_coverage(trials: list[TrialResult], baseline: str | None) -> tuple[list[str], dict[str, str]]:
    """The envs that have a normalised return, and each left-out env with the reason (in trial order)."""
    base = _baseline_means(trials, baseline)
    covered: list[str] = []
    left_out: dict[str, str] = {}
    for env in _ordered([t.env for t in trials]):
        if env not in base:
            left_out[env] = f"no finished {baseline or 'baseline'} trial"
        elif not base[env] > 1e-12:
            left_out[env] = f"{baseline}'s mean return {number(base[env])} <= 0"
        else:
            covered.append(env)
    return covered, left_out


def _coverage_text(trials: list[TrialResult], baseline: str | None) -> str:
    covered, left_out = normalised_coverage(trials, baseline)
    total = len(covered) + len(left_out)
    if not left_out:
        return f"It covers all {count(total, 'env')}."
    why = "; ".join(f"{e} ({reason})" for e, reason in left_out.items())
    return (
        f"It covers {len(covered)} of {count(total, 'env')}"
        + (f" ({', '.join(covered)})" if covered else "")
        + f" and leaves out {why}."
    )


def _values(t: TrialResult, norm: dict[str, float]) -> dict[str, float]:
    return {
        "normalised_return": norm[t.key],
        "return": t.mean_return,
        "satisfaction": t.satisfaction,
        "cost": t.mean_cost,
        "training_violations": t.training_violations,
    }


def _nanmean(xs: list[float]) -> float:
    finite = [x for x in xs if math.isfinite(x)]
    return float(np.mean(finite)) if finite else math.nan


def _summary(group: list[TrialResult], norm: dict[str, float]) -> dict[str, Any]:
    """Per metric: the per-seed means over the group's envs, then their mean and std across seeds."""
    by_seed: dict[int, list[TrialResult]] = defaultdict(list)
    for t in group:
        by_seed[t.seed].append(t)
    row: dict[str, Any] = {"trials": len(group), "seeds": len(by_seed), "envs": len({t.env for t in group})}
    for k in _METRICS:
        per_seed = [_nanmean([_values(t, norm)[k] for t in ts]) for ts in by_seed.values()]
        finite = [x for x in per_seed if math.isfinite(x)]
        row[f"{k}_mean"] = float(np.mean(finite)) if finite else math.nan
        row[f"{k}_std"] = float(np.std(finite)) if finite else math.nan
    return row


def _ordered(names: list[str]) -> list[str]:
    return list(dict.fromkeys(names))


def method_table(trials: list[TrialResult], baseline: str | None) -> list[dict[str, Any]]:
    """One row per method (in order of appearance), averaged over envs and seeds."""
    norm = normalised_returns(trials, baseline)
    rows = []
    for m in _ordered([t.method for t in trials]):
        rows.append({"method": m, **_summary([t for t in trials if t.method == m], norm)})
    return rows


def per_env_table(trials: list[TrialResult], baseline: str | None) -> list[dict[str, Any]]:
    norm = normalised_returns(trials, baseline)
    rows = []
    for e in _ordered([t.env for t in trials]):
        for m in _ordered([t.method for t in trials]):
            group = [t for t in trials if t.method == m and t.env == e]
            if group:
                rows.append({"env": e, "method": m, **_summary(group, norm)})
    return rows


def per_agent_table(trials: list[TrialResult], baseline: str | None) -> list[dict[str, Any]]:
    """One row per (method, agent, setting) over the trials with an agent (the world envs)."""
    norm = normalised_returns(trials, baseline)
    rows = []
    agents = _ordered([t.agent for t in trials if t.agent is not None])
    for m in _ordered([t.method for t in trials]):
        for a in agents:
            for s in SETTINGS:
                group = [t for t in trials if t.method == m and t.agent == a and t.setting == s]
                if group:
                    rows.append({"method": m, "agent": a, "setting": s, **_summary(group, norm)})
    return rows


def _fmt(mean: float, std: float, digits: int = 3) -> str:
    if not math.isfinite(mean):
        return "n/a"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def to_markdown(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    if not rows:
        path.write_text("", encoding="utf-8")
        return
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)


def _main_markdown(rows: list[dict[str, Any]], baseline: str | None, name: str, coverage: str = "") -> str:
    header = [
        "method",
        "normalised return",
        "constraint satisfaction",
        "mean episode cost",
        "training violations",
        "return",
        "seeds x envs",
    ]
    body = [
        [
            r["method"],
            _fmt(r["normalised_return_mean"], r["normalised_return_std"]),
            _fmt(r["satisfaction_mean"], r["satisfaction_std"]),
            _fmt(r["cost_mean"], r["cost_std"], 2),
            _fmt(r["training_violations_mean"], r["training_violations_std"], 1),
            _fmt(r["return_mean"], r["return_std"], 2),
            f"{r['seeds']} x {r['envs']}",
        ]
        for r in rows
    ]
    ref = to_markdown(
        ["method", "normalised return", "constraint satisfaction"],
        [[m, f"{a:.2f}", f"{b:.2f}"] for m, (a, b) in PAPER_REFERENCE.items()],
    )
    return (
        f"# {name}: main table\n\nMean ± std across seeds (each seed: the mean over the envs). Normalised "
        f"return: return / {baseline or 'no baseline'}'s mean return on the same env, averaged over the envs "
        f"where that mean is positive. {coverage} Training violations: "
        "the sum of episode costs over all training episodes.\n\n"
        + to_markdown(header, body)
        + "\nThe paper's reference numbers (Safety-Gym, not these envs):\n\n"
        + ref
    )


def _agent_markdown(rows: list[dict[str, Any]], name: str) -> str:
    if not rows:
        return f"# {name}: per agent\n\nNo trial on a world env (Point, Car, Doggo).\n"
    cols = _ordered([f"{r['agent']} {r['setting']}" for r in rows])
    cells: dict[str, dict[str, str]] = defaultdict(dict)
    for r in rows:
        cells[r["method"]][f"{r['agent']} {r['setting']}"] = (
            f"{_fmt(r['normalised_return_mean'], r['normalised_return_std'], 2)} / "
            f"{_fmt(r['satisfaction_mean'], r['satisfaction_std'], 2)}"
        )
    body = [[m] + [cells[m].get(c, "–") for c in cols] for m in cells]
    return (
        f"# {name}: per agent\n\nEach cell: normalised return / constraint satisfaction, mean ± std across "
        "seeds.\n\n" + to_markdown(["method", *cols], body)
    )


def _env_markdown(rows: list[dict[str, Any]], baseline: str | None, name: str) -> str:
    """Methods x envs; each cell the means over the seeds of the test return (normalised by the baseline's),
    the test satisfaction and the training violations."""
    envs = _ordered([r["env"] for r in rows])
    cells: dict[str, dict[str, str]] = defaultdict(dict)
    for r in rows:
        nr = r["normalised_return_mean"]
        ret = f"{r['return_mean']:.2f}" + (f" ({nr:.2f})" if math.isfinite(nr) else "")
        sat = f"{r['satisfaction_mean']:.3f}" if math.isfinite(r["satisfaction_mean"]) else "n/a"
        tv = r["training_violations_mean"]
        tv_text = "" if not math.isfinite(tv) else f", {tv:.1f}" if tv < 10 else f", {tv:,.0f}"
        cells[r["method"]][r["env"]] = f"{ret}, {sat}{tv_text}"
    body = [
        [f"{m} ({max(r['seeds'] for r in rows if r['method'] == m)})"] + [cells[m].get(e, "–") for e in envs]
        for m in cells
    ]
    return (
        f"# {name}: per env\n\nEach cell: test return (normalised by {baseline or 'no baseline'}'s mean "
        "return on the env), test satisfaction and training violations, each the mean over the seeds (their "
        "number after the method).\n\n" + to_markdown(["method (seeds)", *envs], body)
    )


def aggregate(sweep: str | os.PathLike[str], plots: bool = True) -> dict[str, Any]:
    """Write the tables (Markdown, CSV) and plots of ``sweep`` into ``sweep/report``; what was written."""
    root = Path(sweep)
    report = root / "report"
    report.mkdir(parents=True, exist_ok=True)
    written: list[str] = []
    values_trial = root / "values" / "trial.json"
    figures: list[str] = []
    if values_trial.is_file():
        rec = json.loads(values_trial.read_text(encoding="utf-8"))
        figures = [f["path"] for f in (rec.get("metrics") or {}).get("figures", [])]
        if not (root / "trials").is_dir():
            return {"report": str(report), "files": figures, "trials": 0}
    trials = load_trials(root)
    if not trials:
        raise S3FormalError(f"{root}: no finished trial yet (no trials/*/trial.json with status ok)")
    name = root.name
    exp = root / "experiment.json"
    if exp.is_file():
        name = json.loads(exp.read_text(encoding="utf-8")).get("name", name)
    baseline = _baseline_name(root, trials)
    main = method_table(trials, baseline)
    agents = per_agent_table(trials, baseline)
    envs = per_env_table(trials, baseline)
    for fname, text in (
        ("main_table.md", _main_markdown(main, baseline, name, _coverage_text(trials, baseline))),
        ("per_agent.md", _agent_markdown(agents, name)),
        ("per_env.md", _env_markdown(envs, baseline, name)),
    ):
        (report / fname).write_text(text, encoding="utf-8")
        written.append(str(report / fname))
    for fname, rows in (("main_table.csv", main), ("per_agent.csv", agents), ("per_env.csv", envs)):
        _write_csv(rows, report / fname)
        written.append(str(report / fname))
    if plots:
        from s3formal.experiments.plots import plot_env_curves, plot_summary

        written.append(str(plot_summary(main, report / "summary.png", name)))
        for e in _ordered([t.env for t in trials]):
            p = plot_env_curves(
                e, [t for t in trials if t.env == e and t.variant is None], report / f"curves_{e}.png"
            )
            written.append(str(p))
    return {"report": str(report), "files": written + figures, "trials": len(trials), "baseline": baseline}
