"""``s3formal experiment`` and ``s3formal aggregate``: the command-line side of the sweeps."""

from __future__ import annotations

import argparse
import sys

__all__ = ["add_parsers", "run_aggregate_cmd", "run_experiment_cmd"]


def add_parsers(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``experiment`` and ``aggregate`` subcommands to ``sub`` (no heavy imports)."""
    ex = sub.add_parser("experiment", help="run (or resume) a sweep from a TOML experiment config")
    ex.add_argument("config", help="the experiment config, e.g. experiments/main_table.toml")
    ex.add_argument("--scale", default="smoke", help="the [scale.NAME] to run: smoke, paper, ... (smoke)")
    ex.add_argument("--backend", choices=("local", "ray"), default="local", help="local processes or Ray")
    ex.add_argument("--address", help="with --backend ray: the cluster address (default: a local instance)")
    ex.add_argument("--workers", type=int, help="parallel trials (local default: min(2, CPUs); ray: 2)")
    ex.add_argument("--out", help="the sweep folder (default: runs/<name>-<scale>)")
    ex.add_argument("--no-progress", action="store_true", help="no progress bar")
    ex.add_argument(
        "--rerun-changed",
        action="store_true",
        help="run again, from scratch, the trials recorded with another configuration than the experiment "
        "gives now (without it such stale trials are refused)",
    )
    ex.add_argument(
        "--methods",
        help="run only these rows of the sweep, comma-separated names from the config's methods "
        "(the other rows' trials are kept as they are)",
    )
    ex.add_argument(
        "--envs",
        help="run only these envs of the sweep, comma-separated names as in the trial folders "
        "(e.g. ConstrainedCartPole; the other envs' trials are kept as they are)",
    )
    ex.add_argument("--no-aggregate", action="store_true", help="do not write OUT/report/ afterwards")
    ex.add_argument(
        "--status",
        action="store_true",
        help="run nothing: list each selected trial's state in OUT (done, failed, resumable at its "
        "checkpoint's step, restarts, not started; stale), and a summary",
    )
    ag = sub.add_parser("aggregate", help="tables (Markdown, CSV) and plots of a sweep into DIR/report/")
    ag.add_argument("dir", help="the sweep folder (holds experiment.json and trials/)")
    ag.add_argument("--no-plots", action="store_true", help="tables only")


def _exit_on_sigterm(signum: int, frame: object) -> None:
    raise SystemExit(128 + signum)


def run_experiment_cmd(args: argparse.Namespace) -> int:
    import signal

    from s3formal.experiments.aggregate import aggregate
    from s3formal.experiments.runner import run_experiment
    from s3formal.fmt import count

    if args.status:
        return _status_cmd(args)
    # SIGTERM (a scheduler's kill) unwinds like Ctrl-C, so the local workers are stopped with the sweep
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    summary = run_experiment(
        args.config,
        scale=args.scale,
        backend=args.backend,
        out_dir=args.out,
        workers=args.workers,
        address=args.address,
        progress=not args.no_progress,
        rerun_changed=args.rerun_changed,
        methods=_names(args.methods),
        envs=_names(args.envs),
    )
    print(
        f"{summary['out']}: {count(summary['total'], 'trial')}, {summary['skipped']} already done, "
        f"{summary['ok']} ok, {summary['error']} failed",
        flush=True,
    )
    if not args.no_aggregate and (summary["ok"] or summary["skipped"]):
        report = aggregate(summary["out"])
        print(f"report: {report['report']}")
    return 1 if summary["error"] else 0


# the flags that act on a run only: with --status each is refused rather than ignored
_RUN_ONLY = (
    ("backend", "local"), ("address", None), ("workers", None), ("no_progress", False),
    ("rerun_changed", False), ("no_aggregate", False),
)


def _status_cmd(args: argparse.Namespace) -> int:
    from s3formal.errors import ConfigError
    from s3formal.experiments.status import format_status, sweep_status

    for name, unset in _RUN_ONLY:
        if getattr(args, name) != unset:
            flag = "--" + name.replace("_", "-")
            raise ConfigError(f"status: {flag} acts on a run, and --status runs nothing; leave {flag} out")
    out, rows = sweep_status(
        args.config, scale=args.scale, out_dir=args.out, methods=_names(args.methods), envs=_names(args.envs)
    )
    print(format_status(out, rows), flush=True)
    return 0


def _names(arg: str | None) -> list[str] | None:
    return None if arg is None else [m.strip() for m in arg.split(",") if m.strip()]


def run_aggregate_cmd(args: argparse.Namespace) -> int:
    from s3formal.experiments.aggregate import aggregate

    report = aggregate(args.dir, plots=not args.no_plots)
    for path in report["files"]:
        print(path)
    sys.stdout.flush()
    return 0
