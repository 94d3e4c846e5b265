"""``s3formal print``: the canonical form of a spec, with its comments kept where they were.

The canonical text of each declaration is :func:`s3formal.lang.printer.print_decl` (one line each); the
source's ``#`` comments are put back around them:

* a comment on a line of its own goes before the declaration that follows it (a comment inside a
  declaration written over several lines goes before that declaration), and comments after the last
  declaration stay at the end;
* a comment after code on a line stays at the end of that declaration's line (a second one, from another
  line of the same declaration, follows on a line of its own);
* one blank line is kept where the source had blank lines between declarations or comment blocks.

The language has no strings, so a ``#`` always starts a comment. Parsing the result gives the same module.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from s3formal.lang import ir
from s3formal.lang.printer import print_decl

__all__ = ["print_with_comments"]


@dataclass
class _Item:
    """One printed declaration (or the header) with its comments."""

    line: int  # the source line it starts on
    text: str
    leading: list[str] = field(default_factory=list)
    trailing: list[str] = field(default_factory=list)
    blank_before: bool = False


def _split(line: str) -> tuple[str, str]:
    """``(code, comment)`` of a source line (the comment with its ``#``, or ``""``)."""
    at = line.find("#")
    return (line, "") if at < 0 else (line[:at], line[at:].rstrip())


def _header_line(lines: list[str]) -> int:
    for i, line in enumerate(lines, start=1):
        if _split(line)[0].strip():
            return i
    return 1


def print_with_comments(module: ir.Module, text: str) -> str:
    """The canonical form of ``module`` (parsed from ``text``) with ``text``'s comments kept."""
    lines = text.splitlines()
    items: list[_Item] = []
    if module.name is not None:
        items.append(_Item(_header_line(lines), f"spec {module.name}"))
    items += [_Item(d.span.line, print_decl(d)) for d in module.decls]  # type: ignore[attr-defined]
    items.sort(key=lambda it: it.line)
    code = [no for no, line in enumerate(lines, start=1) if _split(line)[0].strip()]
    pending: list[str] = []  # comment-only lines (and "" for a blank) waiting for the next item
    blank = False  # a blank line before the pending block
    k = -1  # the item the current line belongs to: the last one starting at or before it
    for no, line in enumerate(lines, start=1):
        while k + 1 < len(items) and items[k + 1].line <= no:
            k += 1
            items[k].leading, items[k].blank_before = pending, blank
            pending, blank = [], False
        src, comment = _split(line)
        if not src.strip() and not comment:  # a blank line: at most one is kept
            if pending and pending[-1]:
                pending.append("")
            elif not pending:
                blank = k >= 0
        elif comment and src.strip() and k >= 0:
            items[k].trailing.append(comment)
        elif comment and k >= 0 and _more_code(items, k, no, code):
            items[k].leading.append(comment)  # inside a declaration written over several lines
        elif comment:
            pending.append(comment)
    while pending and not pending[-1]:
        pending.pop()
    return _render(items, pending, blank)


def _more_code(items: list[_Item], k: int, no: int, code: list[int]) -> bool:
    """Whether item ``k`` has code after line ``no`` (so a comment on ``no`` lies inside it)."""
    nxt = items[k + 1].line if k + 1 < len(items) else None
    return any(no < c and (nxt is None or c < nxt) for c in code)


def _render(items: list[_Item], end: list[str], blank_before_end: bool) -> str:
    out: list[str] = []
    for it in items:
        if it.blank_before and out:
            out.append("")
        out += it.leading
        out.append(f"{it.text}  {it.trailing[0]}" if it.trailing else it.text)
        out += it.trailing[1:]
    if end and blank_before_end and out:
        out.append("")
    return "\n".join([*out, *end]) + "\n"
