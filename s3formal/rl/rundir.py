"""A run directory's files, read and written in one place (no torch import until a checkpoint is touched).

* ``config.json``: ``config`` (the resolved configuration, every default filled in), ``cost_source``, the
  envs' and torch's seeds, and ``spec_sha256`` (the spec file's digest, :func:`file_sha256`); the spec's
  path is written relative to the run directory where the two share a folder below the file system's
  root (a checkout moved with its runs still reads them; no machine's path in a committed run) and read
  back absolute;
* ``metrics.csv``: one row per finished episode (:data:`METRIC_FIELDS`);
* ``updates.jsonl``: one JSON object per update;
* ``checkpoint.pt``: written atomically, read with ``torch.load(..., weights_only=True)``.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any

from s3formal.errors import ConfigError
from s3formal.jsonio import encode

__all__ = ["CHECKPOINT", "METRIC_FIELDS", "RunDir", "file_sha256", "portable_path"]

METRIC_FIELDS = ("step", "episode_return", "episode_cost", "episode_length", "satisfaction_rate")
CHECKPOINT = "checkpoint.pt"


def file_sha256(path: str | os.PathLike[str]) -> str:
    """The SHA-256 of a file's bytes (hex)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def portable_path(path: str | os.PathLike[str], base: str | os.PathLike[str]) -> str:
    """``path`` relative to the folder ``base`` where the two share a folder below the root (``/tmp/a``
    and ``/tmp/b/c`` do, ``/tmp/a`` and ``/srv/b`` do not), else absolute."""
    target, start = os.path.abspath(path), os.path.abspath(base)
    try:
        common = os.path.commonpath([target, start])
    except ValueError:  # different drives
        return target
    if os.path.dirname(common) == common:  # only the root in common
        return target
    return os.path.relpath(target, start)


class RunDir:
    """The files of one run directory, read and written only here."""

    def __init__(self, out: str | os.PathLike[str]) -> None:
        self.path = Path(out)
        self.config_json = self.path / "config.json"
        self.metrics = self.path / "metrics.csv"
        self.updates = self.path / "updates.jsonl"
        self.checkpoint = self.path / CHECKPOINT

    def has_run(self) -> bool:
        return self.metrics.exists() or self.checkpoint.exists()

    def can_resume(self) -> bool:
        return self.checkpoint.exists() and self.config_json.exists()

    def meta(self) -> dict[str, Any]:
        """``config.json``: ``config`` (the resolved fields), ``cost_source``, the env and torch seeds."""
        if not self.config_json.is_file():
            raise ConfigError(f"out: {self.path} holds no run (no config.json)")
        meta: dict[str, Any] = json.loads(self.config_json.read_text(encoding="utf-8"))
        if "config" in meta:
            meta["config"] = self._spec_resolved(meta["config"])
        return meta

    def _spec_portable(self, cfg: Any) -> Any:
        """A configuration (dict) with its spec's path made relative to the run (:func:`portable_path`)."""
        if isinstance(cfg, dict) and isinstance(cfg.get("spec"), str):
            return {**cfg, "spec": portable_path(cfg["spec"], self.path)}
        return cfg

    def _spec_resolved(self, cfg: Any) -> Any:
        """The inverse of :meth:`_spec_portable`: the spec's path absolute (an absolute one is kept)."""
        if isinstance(cfg, dict) and isinstance(cfg.get("spec"), str):
            return {**cfg, "spec": os.path.normpath(os.path.join(self.path.resolve(), cfg["spec"]))}
        return cfg

    def relocate_spec(self, spec: str | os.PathLike[str]) -> None:
        """Record ``spec`` as the run's spec in ``config.json`` (written atomically), where a resumed run was
        given the same text at another path (its folder or checkout moved)."""
        meta: dict[str, Any] = json.loads(self.config_json.read_text(encoding="utf-8"))
        meta["config"]["spec"] = portable_path(spec, self.path)
        fd, tmp = tempfile.mkstemp(dir=self.path, prefix=".config.", suffix=".tmp")
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(json.dumps(encode(meta), indent=2, allow_nan=False) + "\n")
        os.replace(tmp, self.config_json)

    def cost_source(self) -> str:
        return str(self.meta().get("cost_source", "env"))  # runs from before the cost setting: the env's

    def start(self, meta: dict[str, Any]) -> None:
        """A new run: ``config.json`` and the CSV header."""
        self.path.mkdir(parents=True, exist_ok=True)
        if "config" in meta:
            meta = {**meta, "config": self._spec_portable(meta["config"])}
        # standard JSON: an unbounded multiplier (inf) as the string "inf" (s3formal.jsonio; from_record)
        text = json.dumps(encode(meta), indent=2, allow_nan=False)
        self.config_json.write_text(text + "\n", encoding="utf-8")
        with open(self.metrics, "w", newline="", encoding="utf-8") as f:
            csv.writer(f, lineterminator="\n").writerow(METRIC_FIELDS)

    def cut_back(self, metric_rows: int, update_rows: int) -> None:
        """Keep what the logs held at the checkpoint (a crash may have written more after it)."""
        _truncate_lines(self.metrics, metric_rows + 1)
        _truncate_lines(self.updates, update_rows)

    def load_checkpoint(self) -> dict[str, Any]:
        import torch

        state: dict[str, Any] = torch.load(self.checkpoint, weights_only=True)
        if "config" in state:  # saved relative to the run (save_checkpoint)
            state["config"] = self._spec_resolved(state["config"])
        return state

    def save_checkpoint(self, state: dict[str, Any]) -> None:
        """Atomically: ``torch.save`` to a temporary file in the same directory, then ``os.replace``. The
        configuration's spec is saved relative to the run, as in ``config.json`` (:meth:`start`), so that
        a checkpoint names no path of the machine that wrote it; :meth:`load_checkpoint` resolves it."""
        import torch

        if "config" in state:
            state = {**state, "config": self._spec_portable(state["config"])}
        fd, tmp = tempfile.mkstemp(prefix=CHECKPOINT + ".", suffix=".tmp", dir=self.path)
        os.close(fd)
        try:
            torch.save(state, tmp)
            os.replace(tmp, self.checkpoint)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


def _truncate_lines(path: Path, keep: int) -> None:
    if not path.exists():
        return
    lines = path.read_bytes().splitlines(keepends=True)
    path.write_bytes(b"".join(lines[:keep]))
