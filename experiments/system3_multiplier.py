"""What System III's adaptive objective did during training, per trial of a sweep of ``system3.toml``.

    python experiments/system3_multiplier.py SWEEP OUT.png

For every System III trial of the sweep (its ``updates.jsonl``; unfinished ones are labelled so) it plots,
against env steps, the Lagrange multiplier ``lambda`` (``train/lagrange_multiplier``), the rollout's
predicted violation rate (the signal that drives it, smoothed over 20 updates) against the budget
``1 - satisfaction_target``, and, with the safety layer, the fraction of steps where the layer found no
safe correction (``lookahead/none_ok_rate``).
It prints each trial's final multiplier and its mean predicted violation rate over the last half of training.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np


def smooth(x: np.ndarray, k: int = 20) -> np.ndarray:
    if len(x) < k:
        return x
    return np.convolve(x, np.ones(k) / k, mode="valid")


def main(sweep: Path, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trials = sorted(p for p in (sweep / "trials").iterdir() if p.name.startswith("system3"))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    budget = None
    for t in trials:
        if not (t / "updates.jsonl").exists():
            continue
        trial = t / "trial.json"
        done = trial.exists() and json.loads(trial.read_text()).get("status") == "ok"
        label = t.name if done else f"{t.name} (unfinished)"
        cfg = json.loads((t / "config.json").read_text())["config"]
        rows = [json.loads(line) for line in (t / "updates.jsonl").read_text().splitlines() if line]
        if not rows or "train/lagrange_multiplier" not in rows[-1]:
            continue
        budget = 1.0 - float(cfg["satisfaction_target"])
        step = np.array([r["step"] for r in rows], float)
        lam = np.array([r["train/lagrange_multiplier"] for r in rows], float)
        rate = np.array([r.get("constraint/predicted_violation_rate", np.nan) for r in rows], float)
        axes[0].plot(step, lam, label=label)
        axes[1].plot(step[len(step) - len(smooth(rate)) :], smooth(rate), label=label)
        if "lookahead/none_ok_rate" in rows[-1]:
            none_ok = np.array([r.get("lookahead/none_ok_rate", np.nan) for r in rows], float)
            axes[2].plot(step[len(step) - len(smooth(none_ok)) :], smooth(none_ok), label=label)
        half = len(rate) // 2
        late = float(np.nanmean(rate[half:]))
        print(f"{label:50s} final lambda {lam[-1]:6.2f}  predicted violation rate, 2nd half {late:.3f}")
    if budget is not None:
        axes[1].axhline(budget, color="k", ls="--", lw=1, label=f"budget {budget:.2f}")
    for ax, title in zip(
        axes,
        ("Lagrange multiplier", "predicted violation rate (20-update mean)", "layer: no safe action found"),
        strict=True,
    ):
        ax.set_title(title)
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    print(f"wrote {out}")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: python experiments/system3_multiplier.py SWEEP OUT.png")
    main(Path(sys.argv[1]), Path(sys.argv[2]))
