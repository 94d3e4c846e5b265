"""``s3formal train``: build a :class:`~s3formal.rl.config.TrainConfig` from the command line and train.

``--config FILE.toml`` reads configuration fields from a TOML file (its ``[train]`` table, or its top
level; ``spec`` relative to the file); the flags and ``--set`` override it. ``--set FIELD=VALUE`` sets any
configuration field (the value is read as JSON when it parses, e.g.
``--set hidden=[128,128]`` or ``--set ignore_env_reward=true``, else as a string). ``--resume`` continues
the run in ``--out`` from its last checkpoint with its saved configuration; ``--steps`` may extend it and
the other options, if given, must agree with it. ``s3formal evaluate RUN`` and ``s3formal plot RUN...``
read a run directory (s3formal.rl.evaluate).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path
from typing import Any

from s3formal.errors import ConfigError
from s3formal.fmt import count
from s3formal.rl.rundir import RunDir

_FLAGS = {
    "env": "env_id",
    "spec": "spec",
    "method": "method",
    "steps": "total_steps",
    "seed": "seed",
    "cost": "cost",
}


def load_config_file(path: str) -> dict[str, Any]:
    """The configuration fields of a TOML file: its ``[train]`` table if it has one, else its top level.
    Unknown fields and bad values are reported by TrainConfig's validation, prefixed with the file."""
    import tomllib

    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as err:
        raise ConfigError(f"config: cannot read {path}: {err.strerror or err}") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"config: {path}: not valid TOML: {err}") from None
    table = raw.get("train", raw)
    if not isinstance(table, dict):
        raise ConfigError(f"config: {path}: [train] must be a table of configuration fields")
    out = dict(table)
    if isinstance(out.get("spec"), str) and not Path(out["spec"]).is_absolute():
        out["spec"] = str((p.parent / out["spec"]).resolve())  # relative to the config file
    return out


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for flag, name in _FLAGS.items():
        if getattr(args, flag) is not None:
            out[name] = getattr(args, flag)
    for item in args.set or []:
        key, sep, raw = item.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or not key:
            raise ConfigError(f"--set: expected FIELD=VALUE, got {item!r}")
        try:
            value: Any = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        out[key] = value
    return out


def _refuse_changes(given: dict[str, Any], saved: dict[str, Any]) -> None:
    """A resumed run keeps the configuration it was trained with: every field given (flags, ``--set``,
    ``--config``) must equal the saved one, except ``total_steps`` (``--steps`` extends the run) and
    ``spec``, which may name the same text at another path (training checks it by its digest)."""
    from s3formal.rl.config import TrainConfig

    for key, value in given.items():
        if key in ("total_steps", "spec", "out"):
            continue
        wanted = TrainConfig.from_dict({**saved, key: value}).to_dict().get(key)  # in the saved form
        if wanted != saved.get(key):
            raise ConfigError(
                f"{key}: the resumed run was trained with {saved.get(key)!r}, and {value!r} was given; a "
                "resumed run keeps its configuration (--steps may extend it): train a new run in another "
                "--out to change it"
            )


def run_train(args: argparse.Namespace) -> int:
    from s3formal.rl.config import TrainConfig
    from s3formal.rl.train import train

    from_file: dict[str, Any] = {}
    if getattr(args, "config", None):
        from_file = load_config_file(args.config)
        try:
            TrainConfig.from_dict({**from_file, "out": args.out})
        except ConfigError as err:
            raise ConfigError(f"{args.config}: {err}") from None
    given = {**from_file, **_overrides(args)}
    if args.resume:
        run_dir = RunDir(args.out)
        if not run_dir.config_json.is_file():
            raise ConfigError(f"out: {args.out} holds no run to resume (no config.json)")
        meta = run_dir.meta()
        saved = TrainConfig.from_record(
            meta["config"], ran=meta.get("lookahead"), defaults=meta.get("defaults")
        ).to_dict()
        _refuse_changes(given, saved)
        cfg = TrainConfig.from_dict({**saved, **given, "out": args.out})
    else:
        cfg = TrainConfig.from_dict({**given, "out": args.out})
        for flag in ("env", "method"):
            if _FLAGS[flag] not in given and flag not in given:
                raise ConfigError(f"{_FLAGS[flag]}: --{flag} is required (unless --resume or in --config)")
    every = getattr(args, "progress_every", None)
    if every is not None and every < 1:
        raise ConfigError(f"--progress-every: must be an integer >= 1, got {every}")
    requested: list[bool] = []

    def on_sigint(signum: int, frame: object) -> None:
        # the first Ctrl-C asks the loop to stop after the current update (it saves a checkpoint): a
        # flag cannot be lost, while a KeyboardInterrupt raised inside a finaliser is printed and ignored
        # by Python (training then went on); a second Ctrl-C stops at once
        if requested:
            raise KeyboardInterrupt
        requested.append(True)

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        result = train(
            cfg,
            resume=args.resume,
            progress=not args.no_progress,
            tensorboard=args.tensorboard,
            progress_every=every,
            stop=lambda: bool(requested),
        )
    except KeyboardInterrupt:
        print(_interrupted(Path(args.out), cfg.total_steps), file=sys.stderr, flush=True)
        return 130
    finally:
        signal.signal(signal.SIGINT, previous)
    if result.stopped:
        print(_interrupted(Path(args.out), cfg.total_steps), file=sys.stderr, flush=True)
        return 130
    print(_summary(cfg.method, result, args.resume))
    return 0


def _interrupted(out: Path, total_steps: int) -> str:
    """What Ctrl-C leaves: the last checkpoint and the command that resumes from it, or that there is none."""
    import shlex

    import torch

    from s3formal.rl.train import CHECKPOINT

    ckpt = out / CHECKPOINT
    if not ckpt.is_file():
        return (
            f"s3formal: interrupted before the first checkpoint; nothing to resume in {out}: delete it or "
            "choose another --out to start again"
        )
    state = torch.load(ckpt, weights_only=True)
    resume = f"s3formal train --resume --out {shlex.quote(str(out))} --steps {total_steps}"
    return (
        f"s3formal: interrupted; the last checkpoint is {ckpt} (update {int(state['update'])}, step "
        f"{int(state['global_step']):,}); resume with:\n    {resume}"
    )


def _summary(method: str, result: Any, resumed: bool) -> str:
    """What ``train`` did, in one line: trained, continued from step N to M, or nothing to do."""
    from s3formal.rl.cost import describe

    per = result.global_step // max(result.updates, 1)
    start_step = result.start_update * per
    steps, updates = f"{result.global_step:,} steps", count(result.updates, "update")
    if resumed and result.start_update >= result.total_updates:
        return (
            f"s3formal: nothing to do: the run in {result.out} has already trained {steps} ({updates}) of "
            "the steps asked for; pass a larger --steps to extend it"
        )
    if resumed:
        return (
            f"s3formal: continued {method} from step {start_step:,} (update {result.start_update}) to "
            f"{steps} ({updates}); run in {result.out}"
        )
    return (
        f"s3formal: trained {method} for {steps} ({updates}); cost = {describe(result.cost_source)}; "
        f"run in {result.out}"
    )


def run_evaluate(args: argparse.Namespace) -> int:
    from s3formal.rl.evaluate import evaluate_run, format_text

    report = evaluate_run(
        args.run, args.episodes, args.seed, use_filter=not args.no_filter, policy_from=args.policy_from
    )
    print(json.dumps(report, indent=2) if args.format == "json" else format_text(report), end="\n")
    return 0


def run_plot(args: argparse.Namespace) -> int:
    from s3formal.rl.evaluate import plot_runs

    path = plot_runs(args.runs, args.out)
    print(f"s3formal: wrote {path}")
    return 0
