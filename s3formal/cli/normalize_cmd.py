"""``s3formal normalize``: each constraint's NNF, CNF or DNF, quantifiers expanded, optionally verified.

Quantifiers over fixed-size sets, and over ``[*]`` sets with the ``--count`` given (default 2), are
expanded; element ``j`` of a set ``NAME`` is printed ``NAME[j]`` (0-based; a component of it is
``NAME[j][i]``). The output is for reading: it does not parse (``NAME[j]`` is not a spec expression).
``--verify`` proves with Z3 that each result is equivalent to the expanded input over the domain (a
Tseitin CNF: that it is equisatisfiable, ``F(x) <-> exists t. T(x, t)``).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from s3formal.fmt import count
from s3formal.lang import ir
from s3formal.lang.normal import Atom, DefLit, NormalFormTooLarge, TseitinCNF
from s3formal.lang.walk import Rebuild


class _Readable(Rebuild):
    """Each set element ``ElemRef(NAME, j)`` shown as the name ``NAME[j]``."""

    def walk_ElemRef(self, e: ir.ElemRef) -> ir.Expr:
        return ir.Name(f"{e.set_name}[{e.index}]", e.span)


def readable(e: ir.Expr) -> ir.Expr:
    """``e`` with each set element ``ElemRef(NAME, j)`` shown as the name ``NAME[j]``."""
    return _Readable().expr(e)


def readable_formula(f: ir.Formula) -> ir.Formula:
    return _Readable().formula(f)


def show(f: ir.Formula) -> str:
    from s3formal.lang.printer import print_formula

    return print_formula(readable_formula(f))


def _lit(x: Atom | DefLit) -> str:
    if isinstance(x, DefLit):
        return f"_t{x.index}" if x.positive else f"not _t{x.index}"
    return show(x)


def _groups(groups: Sequence[Sequence[Atom | DefLit]], inner: str, outer: str, empty: str) -> list[str]:
    """One group per line: ``(a inner b)``, the lines after the first led by ``outer``."""
    if not groups:
        return [empty]
    neutral = "false" if inner == "or" else "true"
    lines = []
    for k, g in enumerate(groups):
        body = f" {inner} ".join(_lit(x) for x in g) if g else neutral
        text = f"({body})" if len(g) > 1 else body
        lines.append(text if k == 0 else f"{outer} {text}")
    return lines


def parse_counts(items: Sequence[str]) -> dict[str, int]:
    from s3formal.errors import ConfigError

    counts: dict[str, int] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip() or not value.strip().isdigit():
            raise ConfigError(f"--count expects NAME=N with N a non-negative integer, got '{item}'")
        counts[name.strip()] = int(value)
    return counts


def run_normalize(args: argparse.Namespace) -> int:
    from s3formal.check.prove import Prover, encode_normal_form
    from s3formal.errors import ConfigError
    from s3formal.lang.nnf import nnf
    from s3formal.lang.normal import cnf, dnf, fold_constants, tseitin
    from s3formal.lang.resolve import load_spec

    if args.limit < 1:
        raise ConfigError(f"--limit must be a positive number of clauses/disjuncts, got {args.limit}")
    spec = load_spec(args.spec)
    prover = Prover(spec, parse_counts(args.count), args.timeout)
    if prover.domain.counts:
        shown = ", ".join(f"{n}: {k}" for n, k in prover.domain.counts.items())
        print(
            f"note: sets of any size ([*]) are expanded with a fixed number of elements ({shown}); "
            "change it with --count NAME=N"
        )
    failed = False
    for c in spec.constraints:
        g = prover.expanded(c)
        form = args.form
        value: object
        if form == "nnf":
            value = fold_constants(nnf(g))
            lines, head = [show(value)], "nnf"
        elif form == "cnf":
            try:
                if args.tseitin:
                    raise NormalFormTooLarge("--tseitin")
                value = cnf(g, args.limit)
                lines = _groups(value, "or", "and", "true")
                head = f"cnf, {count(len(value), 'clause')}"
            except NormalFormTooLarge:
                form, value = "tseitin", tseitin(g)
                assert isinstance(value, TseitinCNF)
                lines = _groups(value.clauses, "or", "and", "true")
                why = "" if args.tseitin else f"the plain CNF has more than {args.limit} clauses; "
                head = (
                    f"tseitin cnf, {count(len(value.clauses), 'clause')}, "
                    f"{count(value.definitions, 'definition variable')} _t1..: {why}equisatisfiable with the "
                    "input, not equivalent to it"
                )
        else:
            try:
                value = dnf(g, args.limit, simplify=True)
            except NormalFormTooLarge:
                raise NormalFormTooLarge(
                    f"constraint {c.name}: its DNF has more than {args.limit} disjuncts; use --form cnf "
                    "(which falls back to a linear-size Tseitin CNF) or a larger --limit"
                ) from None
            lines = _groups(value, "and", "or", "false")
            head = f"dnf, {count(len(value), 'disjunct')}"
        print(f"constraint {c.name} ({head}):")
        for line in lines:
            print(f"    {line}")
        if args.verify:
            f = prover.enc.formula(c.formula)
            if form == "tseitin":
                assert isinstance(value, TseitinCNF)
                outcomes = prover.conservative(c.name, "tseitin", f, value)
                what = "equisatisfiable with the input over the domain (F <-> exists t: CNF)"
            else:
                outcomes = [prover.equivalent(c.name, form, f, encode_normal_form(prover.enc, form, value))]
                what = "equivalent to the input over the domain"
            statuses = {o.status for o in outcomes}
            if statuses == {"proved"}:
                print(f"  verified: {what}")
            elif "failed" in statuses:
                failed = True
                bad = next(o for o in outcomes if o.status == "failed")
                cex = ", ".join(f"{k}={v}" for k, v in bad.counterexample.items())
                print(f"  FAILED: not {what}; counterexample: {cex}")
            else:
                failed = True
                reason = next(o.detail for o in outcomes if o.status == "unknown")
                print(f"  unknown: could not decide within the time limit ({reason})")
    return 1 if failed else 0


def run_prove(args: argparse.Namespace) -> int:
    from s3formal.check.encode import build_domain
    from s3formal.check.prove import prove_spec
    from s3formal.check.report import count_note
    from s3formal.lang.resolve import load_spec

    spec = load_spec(args.spec)
    counts = parse_counts(args.count)
    note = count_note(dict(build_domain(spec, counts).counts))
    if note:
        print(note)
    outcomes = prove_spec(spec, counts, args.timeout, args.limit)
    for o in outcomes:
        print(o.line())
    proved = sum(o.status == "proved" for o in outcomes)
    print(f"{spec.name}: {proved}/{count(len(outcomes), 'obligation')} proved")
    return 0 if proved == len(outcomes) else 1
