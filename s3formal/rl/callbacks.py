"""The training loop's side effects as callbacks (as in Stable-Baselines3), and the run directory's reader.

:func:`s3formal.rl.train.train` runs the updates; everything it leaves behind is a callback's: the episode
rows of ``metrics.csv`` (:class:`CsvLog`), the statistics of ``updates.jsonl`` (:class:`JsonlLog`),
TensorBoard's events (:class:`TensorBoardLog`), the progress on stderr (:class:`ProgressLog`) and the
atomic checkpoints (:class:`Checkpointer`). Each is called, in the order given, with the loop's
:class:`Progress` state:

* ``on_start(run)`` once, before the first update of this call (new or resumed);
* ``on_update(run, stats, rows)`` after each update (``run.update`` updates done, ``run.global_step`` env
  steps, ``stats`` the update's statistics, ``rows`` the episodes that ended in its rollout);
* ``on_end(run)`` once, always (also after an error), to flush and close.

The files themselves are :class:`~s3formal.rl.rundir.RunDir`'s.
"""

from __future__ import annotations

import csv
import json
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from s3formal.errors import ConfigError
from s3formal.rl.cost import Row
from s3formal.rl.rundir import RunDir

__all__ = [
    "Callback",
    "Checkpointer",
    "CsvLog",
    "JsonlLog",
    "Progress",
    "ProgressLog",
    "TensorBoardLog",
]

@dataclass
class Progress:
    """The loop's state that the callbacks see (and the checkpoint records)."""

    run_dir: RunDir
    total: int  # the run's planned updates
    steps_per_update: int
    update: int = 0  # updates done
    global_step: int = 0  # env steps done, all envs
    metric_rows: int = 0  # rows in metrics.csv (after its header)
    update_rows: int = 0  # lines in updates.jsonl
    state: Callable[[], dict[str, Any]] = field(default=lambda: {})  # the learner's checkpoint state


class Callback:
    """A hook into the training loop; the default methods do nothing."""

    def on_start(self, run: Progress) -> None:
        pass

    def on_update(self, run: Progress, stats: dict[str, float], rows: list[Row]) -> None:
        pass

    def on_end(self, run: Progress) -> None:
        pass


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


class CsvLog(Callback):
    """One row per finished episode in ``metrics.csv`` (METRIC_FIELDS)."""

    def on_update(self, run: Progress, stats: dict[str, float], rows: list[Row]) -> None:
        with open(run.run_dir.metrics, "a", newline="", encoding="utf-8") as f:
            csv.writer(f, lineterminator="\n").writerows(rows)
        run.metric_rows += len(rows)


class JsonlLog(Callback):
    """One JSON object per update in ``updates.jsonl``: the update, the step and the statistics (non-finite
    values as null)."""

    def on_update(self, run: Progress, stats: dict[str, float], rows: list[Row]) -> None:
        record = {"update": run.update, "step": run.global_step, **{k: _finite(v) for k, v in stats.items()}}
        with open(run.run_dir.updates, "a", encoding="utf-8") as f:
            f.write(json.dumps(record) + "\n")
        run.update_rows += 1


def tensorboard_writer_class() -> Any:
    """TensorBoard's SummaryWriter, or a ConfigError saying how to get it (before training starts)."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as err:
        raise ConfigError(
            f"tensorboard: logging to TensorBoard needs the tensorboard package ({err}); install it with "
            "'pip install tensorboard' or train without --tensorboard"
        ) from None
    return SummaryWriter


class TensorBoardLog(Callback):
    """Every update's statistics and the episodes, to ``out/tensorboard``."""

    def __init__(self) -> None:
        self.writer_cls = tensorboard_writer_class()
        self.writer: Any = None

    def on_start(self, run: Progress) -> None:
        self.writer = self.writer_cls(str(run.run_dir.path / "tensorboard"))

    def on_update(self, run: Progress, stats: dict[str, float], rows: list[Row]) -> None:
        for k, v in stats.items():
            if math.isfinite(v):
                self.writer.add_scalar(k, v, run.global_step)
        for row in rows:
            self.writer.add_scalar("episode/return", row[1], row[0])
            self.writer.add_scalar("episode/cost", row[2], row[0])
            self.writer.add_scalar("episode/satisfaction_rate", row[4], row[0])

    def on_end(self, run: Progress) -> None:
        if self.writer is not None:
            self.writer.close()


class ProgressLog(Callback):
    """Progress over the updates on stderr, with the last episodes' mean return and cost: a rich bar on a
    terminal; elsewhere (a file, a pipe, a CI log) one plain line every ``every`` updates and at the last,
    flushed at once (``every`` None: about 20 lines per run)."""

    def __init__(self, every: int | None = None) -> None:
        self.every_arg = every
        self.bar: Any = None

    def on_start(self, run: Progress) -> None:
        self.every = self.every_arg if self.every_arg is not None else max(1, -(-run.total // 20))
        if run.update >= run.total or not sys.stderr.isatty():
            return
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeRemainingColumn
        from rich.progress import Progress as Bar

        self.bar = Bar(
            TextColumn("[bold]train"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("updates  {task.fields[info]}"),
            TimeRemainingColumn(),
            console=Console(stderr=True),
            transient=False,
        )
        self.task = self.bar.add_task("train", total=run.total, completed=run.update, info="")
        self.bar.start()

    def on_update(self, run: Progress, stats: dict[str, float], rows: list[Row]) -> None:
        info = f"step {run.update * run.steps_per_update:,}"
        if rows:
            info += f"  return {np.nanmean([r[1] for r in rows]):.2f}"
            costs = [r[2] for r in rows if math.isfinite(r[2])]
            info += f"  cost {np.mean(costs):.2f}" if costs else ""
        if self.bar is not None:
            self.bar.update(self.task, completed=run.update, info=info)
        elif run.update % self.every == 0 or run.update == run.total:
            print(f"train: update {run.update}/{run.total}  {info}", file=sys.stderr, flush=True)

    def on_end(self, run: Progress) -> None:
        if self.bar is not None:
            self.bar.stop()


class Checkpointer(Callback):
    """An atomic checkpoint every ``every`` updates and after the last; with ``stop_after``, also where the
    loop stopped early (as an interruption would)."""

    def __init__(self, every: int) -> None:
        self.every = every
        self.saved_at = -1

    def save(self, run: Progress) -> None:
        state = {
            "update": run.update,
            "global_step": run.global_step,
            "metric_rows": run.metric_rows,
            "update_rows": run.update_rows,
            **run.state(),
        }
        run.run_dir.save_checkpoint(state)
        self.saved_at = run.update

    def on_update(self, run: Progress, stats: dict[str, float], rows: list[Row]) -> None:
        if run.update % self.every == 0 or run.update == run.total:
            self.save(run)
