"""The ``s3formal`` command line: a thin layer over the library.

Commands import what they need when they run, so that ``s3formal check`` never imports torch or cvxpy.
Errors the user can fix are printed as one clear message (specs: ``FILE:LINE:COL: error: ...`` with the
source line and a caret) and never as a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from s3formal import __version__
from s3formal.errors import S3FormalError, SpecError

EXIT_OK, EXIT_FINDINGS, EXIT_SPEC = 0, 1, 2


_Sub = argparse._SubParsersAction  # type: ignore[type-arg]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="s3formal",
        description="First-order safety constraints for RL: check them with Z3, evaluate and compile them.",
    )
    p.add_argument("--version", action="version", version=f"s3formal {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for add in _BUILDERS:  # in the order of the help's list of commands
        add(sub)

    from s3formal.experiments.cli import add_parsers as add_experiment_parsers  # argparse only

    add_experiment_parsers(sub)  # experiment CONFIG, aggregate DIR
    return p


def _format(p: argparse.ArgumentParser, choices: tuple[str, ...], default: str) -> None:
    p.add_argument("--format", choices=choices, default=default, help=f"output format (default: {default})")


def _count(p: argparse.ArgumentParser, help: str) -> None:
    p.add_argument("--count", action="append", default=[], metavar="NAME=N", help=help)


def _timeout(p: argparse.ArgumentParser, default: float, help: str) -> None:
    p.add_argument("--timeout", type=float, default=default, metavar="S", help=help)


def _limit(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument(
        "--limit", type=int, default=256, metavar="N", help=f"most clauses/disjuncts per {what} (256)"
    )


def _add_eval(sub: _Sub) -> None:
    ev = sub.add_parser(
        "eval",
        help="evaluate a spec on states read from a JSONL file",
        epilog="exit status:\n"
        "  0  every line was evaluated (whatever the verdicts)\n"
        "  1  some line could not be read or evaluated (its output line is an error)\n"
        "  2  the spec could not be read, or an option or a file is invalid",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ev.add_argument("spec", help="the .s3 spec file")
    ev.add_argument("--input", "-i", default="-", help="JSONL input, one state per line ('-': stdin)")
    ev.add_argument("--output", "-o", default="-", help="where to write the results ('-': stdout)")
    _format(ev, ("json", "text"), "text")
    ev.add_argument(
        "--dtype",
        choices=("float64", "float32"),
        default="float64",
        help="the float type of the evaluation (default: float64; float32 is faster, less precise)",
    )
    ev.add_argument("--no-distance", action="store_true", help="skip the distance to the feasible set")


def _add_check(sub: _Sub) -> None:
    ck = sub.add_parser("check", help="check a spec with Z3: contradictory, vacuous, redundant constraints")
    ck.add_argument("spec", help="the .s3 spec file")
    _format(ck, ("json", "text", "sarif"), "text")
    _count(ck, "check the [*] set NAME with N elements (default 2); repeatable")
    ck.add_argument(
        "--strict", action="store_true", help="exit 1 on layout_dependent and unknown findings too"
    )
    _timeout(ck, 2.0, "seconds per solver question (default 2)")


def _add_normalize(sub: _Sub) -> None:
    nf = sub.add_parser("normalize", help="print each constraint's NNF, CNF or DNF (quantifiers expanded)")
    nf.add_argument("spec", help="the .s3 spec file")
    nf.add_argument("--form", choices=("nnf", "cnf", "dnf"), default="nnf", help="normal form (default: nnf)")
    _count(nf, "expand the [*] set NAME with N elements")
    _limit(nf, "constraint")
    nf.add_argument("--tseitin", action="store_true", help="with --form cnf: always give the Tseitin CNF")
    nf.add_argument("--verify", action="store_true", help="prove each result equivalent to the input (Z3)")
    _timeout(nf, 10.0, "seconds per Z3 question (default 10)")


def _add_prove(sub: _Sub) -> None:
    pv = sub.add_parser("prove", help="prove margin soundness and normal-form equivalence with Z3")
    pv.add_argument("spec", help="the .s3 spec file")
    _count(pv, "check the [*] set NAME with N elements")
    _timeout(pv, 10.0, "seconds per obligation (default 10)")
    _limit(pv, "normal form")


def _add_print(sub: _Sub) -> None:
    pr = sub.add_parser("print", help="parse a spec and print it back in canonical form, comments kept")
    pr.add_argument("spec", help="the .s3 spec file")
    pr.add_argument("--no-comments", action="store_true", help="leave the comments out")


def _add_train(sub: _Sub) -> None:
    tr = sub.add_parser("train", help="train an RL agent (PPO, PPO-Lag, TRPO, TRPO-Lag, A2C, System III)")
    tr.add_argument(
        "--help-fields",
        action=_HelpFields,
        help="list every configuration field with its default and meaning, and exit",
    )
    tr.add_argument(
        "--config", help="a TOML file of configuration fields (a table [train] or top level); flags win"
    )
    tr.add_argument("--env", help="gymnasium environment id, e.g. s3formal/SlipperyGrid-v0")
    tr.add_argument(
        "--spec",
        help="the .s3 safety spec: System III's constraint, the cost with --cost spec, satisfaction for all; "
        "optional for plain methods (then no satisfaction is reported)",
    )
    tr.add_argument("--method", choices=("ppo", "ppo-lag", "trpo", "trpo-lag", "a2c", "system3"))
    tr.add_argument("--steps", type=int, help="total env steps, all envs together")
    tr.add_argument("--seed", type=int, help="random seed (default 0)")
    tr.add_argument(
        "--cost",
        choices=("auto", "env", "spec", "spec-graded"),
        help="the cost: the env's info['cost'], the spec's (1 per violating step; spec-graded: "
        "1 - exp(-dist/constraint_scale)), or auto: the env's when it has one, else the spec's (default)",
    )
    tr.add_argument("--out", required=True, help="run directory: config.json, metrics.csv, checkpoint.pt")
    tr.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    tr.add_argument("--set", action="append", metavar="FIELD=VALUE", help="set any config field (repeatable)")
    tr.add_argument(
        "--no-progress", action="store_true", help="no progress (a bar on a terminal, else plain lines)"
    )
    tr.add_argument(
        "--progress-every",
        type=int,
        metavar="N",
        help="when stderr is not a terminal: a progress line every N updates (default: about 20 per run)",
    )
    tr.add_argument(
        "--tensorboard", action="store_true", help="also log to OUT/tensorboard (needs tensorboard)"
    )


def _add_evaluate(sub: _Sub) -> None:
    es = sub.add_parser("evaluate", help="run test episodes of a trained run with the deterministic policy")
    es.add_argument("run", help="the run directory (config.json, checkpoint.pt)")
    es.add_argument("--episodes", type=int, default=10, help="number of test episodes (default 10)")
    es.add_argument("--seed", type=int, help="first test episode's seed (default: run seed + 10000)")
    _format(es, ("json", "text"), "json")
    es.add_argument(
        "--no-filter", action="store_true", help="act without the run's look-ahead filter (the policy alone)"
    )
    es.add_argument(
        "--policy-from",
        metavar="OTHER",
        help="let the run OTHER's policy (same env) propose the actions, corrected by this run's filter",
    )


def _add_envs(sub: _Sub) -> None:
    en = sub.add_parser("envs", help="list the s3formal/ gymnasium ids with their spaces and shipped specs")
    _format(en, ("json", "text"), "text")


def _add_plot(sub: _Sub) -> None:
    pl = sub.add_parser("plot", help="learning curves (episode return and cost vs step) of runs")
    pl.add_argument("runs", nargs="+", help="run directories (e.g. one per seed): mean and spread")
    pl.add_argument("--out", required=True, help="the image to write (.png)")


_BUILDERS = (
    _add_eval,
    _add_check,
    _add_normalize,
    _add_prove,
    _add_print,
    _add_train,
    _add_evaluate,
    _add_envs,
    _add_plot,
)


class _HelpFields(argparse.Action):
    """``train --help-fields``: print the configuration fields and exit (like --help: no --out needed)."""

    def __init__(self, option_strings: Sequence[str], dest: str, help: str | None = None) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, help=help)

    def __call__(self, parser: argparse.ArgumentParser, *args: object) -> None:
        from s3formal.rl.fields import format_fields

        sys.stdout.write(format_fields())
        parser.exit()


def _cmd_envs(args: argparse.Namespace) -> int:
    from s3formal.cli.envs_cmd import run_envs

    return run_envs(args)


def _cmd_eval(args: argparse.Namespace) -> int:
    from s3formal.cli.eval_cmd import evaluate_lines, write_results
    from s3formal.lang.resolve import load_spec

    spec = load_spec(args.spec)
    try:
        src = sys.stdin if args.input == "-" else open(args.input, encoding="utf-8")  # noqa: SIM115
    except OSError as err:
        print(f"s3formal: error: cannot read input {args.input}: {err.strerror}", file=sys.stderr)
        return EXIT_SPEC
    try:
        out = sys.stdout if args.output == "-" else open(args.output, "w", encoding="utf-8")  # noqa: SIM115
    except OSError as err:
        print(f"s3formal: error: cannot write {args.output}: {err.strerror}", file=sys.stderr)
        return EXIT_SPEC
    with src, out:
        lines = (line.rstrip("\n") for line in src)
        errors = write_results(
            evaluate_lines(spec, lines, args.dtype, not args.no_distance), out, args.format
        )
    return EXIT_FINDINGS if errors else EXIT_OK


def _cmd_train(args: argparse.Namespace) -> int:
    from s3formal.cli.train_cmd import run_train

    return run_train(args)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from s3formal.cli.train_cmd import run_evaluate

    return run_evaluate(args)


def _cmd_plot(args: argparse.Namespace) -> int:
    from s3formal.cli.train_cmd import run_plot

    return run_plot(args)


def _cmd_print(args: argparse.Namespace) -> int:
    from s3formal.cli.print_cmd import print_with_comments
    from s3formal.lang.printer import print_module
    from s3formal.lang.resolve import load_spec

    spec = load_spec(args.spec)
    text = Path(args.spec).read_text(encoding="utf-8")
    keep = not args.no_comments
    sys.stdout.write(print_with_comments(spec.module, text) if keep else print_module(spec.module))
    return EXIT_OK


def _cmd_check(args: argparse.Namespace) -> int:
    from s3formal.check.findings import check_spec
    from s3formal.check.report import to_json, to_sarif, to_text
    from s3formal.errors import ConfigError
    from s3formal.lang.resolve import load_spec

    counts: dict[str, int] = {}
    for item in args.count:
        name, sep, value = item.partition("=")
        if not sep or not name.strip() or not value.strip().isdigit():
            raise ConfigError(f"--count expects NAME=N with N a non-negative integer, got '{item}'")
        counts[name.strip()] = int(value)
    if not args.timeout > 0:
        raise ConfigError(f"--timeout must be a positive number of seconds, got {args.timeout:g}")
    try:
        spec = load_spec(args.spec)
    except SpecError as err:
        if args.format == "text":
            raise
        from s3formal.check.report import error_json, error_sarif

        sys.stdout.write((error_json(err) if args.format == "json" else error_sarif(err)) + "\n")
        return EXIT_SPEC
    report = check_spec(spec, counts, args.timeout)
    render = {"json": lambda r: to_json(r) + "\n", "sarif": lambda r: to_sarif(r) + "\n", "text": to_text}
    sys.stdout.write(render[args.format](report))
    return report.exit_code(args.strict)


def _cmd_normalize(args: argparse.Namespace) -> int:
    from s3formal.cli.normalize_cmd import run_normalize

    _positive_timeout(args.timeout)
    return run_normalize(args)


def _cmd_prove(args: argparse.Namespace) -> int:
    from s3formal.cli.normalize_cmd import run_prove

    _positive_timeout(args.timeout)
    return run_prove(args)


def _positive_timeout(timeout: float) -> None:
    from s3formal.errors import ConfigError

    if not timeout > 0:
        raise ConfigError(f"--timeout must be a positive number of seconds, got {timeout:g}")


def _cmd_experiment(args: argparse.Namespace) -> int:
    from s3formal.experiments.cli import run_experiment_cmd

    return run_experiment_cmd(args)


def _cmd_aggregate(args: argparse.Namespace) -> int:
    from s3formal.experiments.cli import run_aggregate_cmd

    return run_aggregate_cmd(args)


COMMANDS = {
    "eval": _cmd_eval,
    "print": _cmd_print,
    "check": _cmd_check,
    "normalize": _cmd_normalize,
    "prove": _cmd_prove,
    "train": _cmd_train,
    "evaluate": _cmd_evaluate,
    "plot": _cmd_plot,
    "envs": _cmd_envs,
    "experiment": _cmd_experiment,
    "aggregate": _cmd_aggregate,
}


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return EXIT_SPEC
    try:
        return COMMANDS[args.command](args)
    except SpecError as err:
        print(str(err), file=sys.stderr)
        return EXIT_SPEC
    except S3FormalError as err:
        print(f"s3formal: error: {err}", file=sys.stderr)
        return EXIT_SPEC
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
