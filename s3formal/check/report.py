"""The text, JSON and SARIF forms of a ``check`` report (the JSON one is the contract's, section 8).

SARIF 2.1.0 is the format code-scanning tools read: one run, one rule per finding kind, one result per
finding, located at the source of each constraint involved (the first is the primary location).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

from s3formal.check.findings import Finding, Report
from s3formal.errors import SpecError
from s3formal.fmt import count
from s3formal.jsonio import dumps


def _position(report: Report, name: str) -> dict[str, Any]:
    """Where a constraint stands: ``{"constraint", "file", "line", "col"}`` (no line/col if unknown)."""
    out: dict[str, Any] = {"constraint": name, "file": report.spec.filename}
    try:
        c = report.spec.constraint(name)
    except KeyError:
        return out
    return {**out, "line": c.span.line, "col": c.span.col}


def to_json(report: Report) -> str:
    """The contract's JSON report; each finding also carries the ``file``, ``line`` and ``col`` of its
    first constraint and ``locations``: one ``{"constraint", "file", "line", "col"}`` per constraint
    involved (``constraints``, then ``implied_by``), as the text and SARIF forms locate them."""
    data = report.to_json()
    for f, out in zip(report.findings, data["findings"], strict=True):
        locs = [_position(report, n) for n in [*f.constraints, *(f.implied_by or [])]]
        first = locs[0] if locs else {"file": report.spec.filename}
        out.update({k: first[k] for k in ("file", "line", "col") if k in first}, locations=locs)
    return dumps(data)


def error_json(err: SpecError) -> str:
    """A spec that could not be read, as ``check --format json`` reports it (exit status 2)."""
    error = {"file": err.filename, "line": err.line, "col": err.col, "message": err.message}
    return dumps({"spec": None, "status": "error", "findings": [], "error": error})


def error_sarif(err: SpecError) -> str:
    """A spec that could not be read, as a SARIF log with one ``spec-error`` result at its position."""
    uri = Path(err.filename).as_posix()
    region: dict[str, Any] = {"startLine": err.line, "startColumn": err.col}
    if err.source_line:
        region["snippet"] = {"text": err.source_line}
    result = {
        "ruleId": "spec-error",
        "level": "error",
        "message": {"text": err.message},
        "locations": [{"physicalLocation": {"artifactLocation": {"uri": uri}, "region": region}}],
    }
    rule = {
        "id": "spec-error",
        "name": "spec-error",
        "shortDescription": {"text": "The spec could not be read (a syntax, name or type error)."},
        "defaultConfiguration": {"level": "error"},
    }
    return dumps(_sarif_log([rule], [result], {"status": "error"}))


def _where(report: Report, name: str) -> list[str]:
    spec = report.spec
    try:
        c = spec.constraint(name)
    except KeyError:
        return [f"  {name}"]
    out = [f"  {spec.filename}:{c.span.line}:{c.span.col}: {name}"]
    line = spec.source_line(c.span.line)
    if line:
        out.append(f"      {line.strip()}")
    return out


def _finding(report: Report, f: Finding) -> list[str]:
    out = [f"{report.spec.filename}: {f.kind}: {f.message}"]
    for name in f.constraints:
        out += _where(report, name)
    if f.implied_by:
        out.append("  implied by:")
        for name in f.implied_by:
            out += ["  " + line for line in _where(report, name)]
    if f.reason and f.reason not in f.message:
        out.append(f"  reason: {f.reason}")
    if f.counts:
        shown = ", ".join(f"{k} elements in {n}" for n, k in f.counts.items())
        out.append(f"  (checked with {shown})")
    return out


def count_note(counts: dict[str, int]) -> str | None:
    """The note that ``[*]`` sets were checked with a fixed number of elements (``check``, ``prove``)."""
    if not counts:
        return None
    shown = ", ".join(f"{n}: {k}" for n, k in counts.items())
    return (
        f"note: sets of any size ([*]) are checked with a fixed number of elements ({shown}); "
        "change it with --count NAME=N"
    )


def to_text(report: Report) -> str:
    lines: list[str] = []
    note = count_note(report.counts)
    if note:
        lines.append(note)
    for f in report.findings:
        lines += _finding(report, f)
    n = len(report.spec.constraints)
    if report.findings:
        kinds = Counter(f.kind for f in report.findings)
        summary = ", ".join(f"{k} {kind}" for kind, k in kinds.items())
        total = len(report.findings)
        lines.append(f"{report.spec.name}: {count(total, 'finding')} ({summary}) in {count(n, 'constraint')}")
    else:
        lines.append(f"{report.spec.name}: ok ({count(n, 'constraint')}, no findings)")
    return "\n".join(lines) + "\n"


SARIF_SCHEMA = "https://json.schemastore.org/sarif-2.1.0.json"
_RULES = {
    "contradiction": ("error", "No state in the domain satisfies these constraints together."),
    "vacuous": ("warning", "The constraint holds everywhere in the domain: it constrains nothing."),
    "redundant": ("warning", "The constraint is implied by the others."),
    "layout_dependent": ("note", "Some layout of the objects leaves no state that satisfies the spec."),
    "unknown": ("note", "The solver could not decide a question within its limits."),
}


def _location(report: Report, name: str) -> dict[str, Any] | None:
    try:
        c = report.spec.constraint(name)
    except KeyError:
        return None
    uri = Path(report.spec.filename).as_posix()
    region = {"startLine": c.span.line, "startColumn": c.span.col}
    snippet = report.spec.source_line(c.span.line)
    if snippet:
        region["snippet"] = {"text": snippet}  # type: ignore[assignment]
    return {
        "physicalLocation": {"artifactLocation": {"uri": uri}, "region": region},
        "logicalLocations": [{"name": name, "kind": "member"}],
    }


def to_sarif(report: Report) -> str:
    """The report as a SARIF 2.1.0 log."""
    rules = [
        {
            "id": kind,
            "name": kind,
            "shortDescription": {"text": text},
            "defaultConfiguration": {"level": level},
        }
        for kind, (level, text) in _RULES.items()
    ]
    results = []
    for f in report.findings:
        names = list(f.constraints) + list(f.implied_by or [])
        locs = [loc for loc in (_location(report, n) for n in names) if loc is not None]
        result: dict[str, Any] = {
            "ruleId": f.kind,
            "level": _RULES.get(f.kind, ("note", ""))[0],
            "message": {"text": f.message},
            "locations": locs[:1],
            "properties": f.to_json(),
        }
        if len(locs) > 1:
            result["relatedLocations"] = [dict(loc, id=i) for i, loc in enumerate(locs[1:], start=1)]
        results.append(result)
    properties = {"spec": report.spec.name, "status": report.status, "counts": report.counts}
    return dumps(_sarif_log(rules, results, properties))


def _sarif_log(rules: list[dict[str, Any]], results: list[dict[str, Any]], properties: dict[str, Any]) -> Any:
    from s3formal import __version__

    driver = {"name": "s3formal check", "version": __version__, "rules": rules}
    return {
        "$schema": SARIF_SCHEMA,
        "version": "2.1.0",
        "runs": [{"tool": {"driver": driver}, "results": results, "properties": properties}],
    }
