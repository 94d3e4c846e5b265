"""The sweep report's plots: the main table as bars, and each env's learning curves per method."""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from s3formal.experiments.aggregate import TrialResult, _ordered
from s3formal.fmt import count

__all__ = ["plot_env_curves", "plot_summary"]


def _binned(step: np.ndarray, y: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Mean of the values whose step lies in each bin (grid[i-1], grid[i]], carried forward."""
    out, last, lo = np.full(grid.size, np.nan), math.nan, -math.inf
    for i, hi in enumerate(grid):
        sel = (step > lo) & (step <= hi)
        if sel.any():
            last = float(y[sel].mean())
        out[i], lo = last, hi
    return out


def plot_summary(rows: list[dict[str, Any]], path: Path, name: str) -> Path:
    """Bars per method, mean ± std across seeds: normalised return, constraint satisfaction at evaluation,
    and cumulative training violations (the main table at a glance)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (
        ("normalised_return", "normalised return"),
        ("satisfaction", "constraint satisfaction (evaluation)"),
        ("training_violations", "training violations (sum of episode costs)"),
    )
    names = [r["method"] for r in rows]
    x = np.arange(len(names))
    fig, axes = plt.subplots(1, 3, figsize=(4.2 * 3, 3.6 + 0.12 * max(len(n) for n in names)))
    for ax, (k, title) in zip(axes, panels, strict=True):
        mean = np.array([r[f"{k}_mean"] for r in rows], dtype=float)
        std = np.array([r[f"{k}_std"] for r in rows], dtype=float)
        ax.bar(x, np.nan_to_num(mean), yerr=np.nan_to_num(std), capsize=3, color="#4c72b0")
        ax.set_xticks(x, names, rotation=35, ha="right")
        ax.set_title(title, fontsize=10)
        if k == "satisfaction":
            lo = np.nanmin(mean - std) if np.isfinite(mean).any() else 0.0
            ax.set_ylim(max(0.0, min(0.9, float(lo) - 0.02)), 1.0)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"{name}: mean ± std across seeds", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_env_curves(env: str, trials: list[TrialResult], path: Path, bins: int = 40) -> Path:
    """Episode return and cumulative training violations against env steps, per method: mean ± std."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from s3formal.rl.evaluate import read_curve

    curves = {t.key: read_curve(t.dir) for t in trials}
    ends = [float(c[0].max()) for c in curves.values() if c[0].size]
    end = max(ends) if ends else 1.0
    grid = np.linspace(end / bins, end, bins)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for m in _ordered([t.method for t in trials]):
        group = [curves[t.key] for t in trials if t.method == m]
        rets = np.stack([_binned(s, r, grid) for s, r, _ in group])
        viol = np.stack(
            [_binned(s, np.cumsum(c), grid) if s.size else np.full(grid.size, np.nan) for s, _, c in group]
        )
        for ax, ys in ((axes[0], rets), (axes[1], viol)):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # bins before any episode ended
                mean, std = np.nanmean(ys, 0), np.nanstd(ys, 0)
            (line,) = ax.plot(grid, mean, label=f"{m} ({count(len(group), 'seed')})")
            ax.fill_between(grid, mean - std, mean + std, alpha=0.2, color=line.get_color())
    for ax, label in ((axes[0], "episode return"), (axes[1], "cumulative violations (episode cost)")):
        ax.set_xlabel("env steps")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    fig.suptitle(f"{env}: mean ± std across seeds")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
