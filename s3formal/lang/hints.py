"""Clearer syntax errors from the token before the one the parser stopped at (s3formal.lang.parser).

Only the error path imports this module.
"""

from __future__ import annotations

import difflib
from typing import Any

from lark import Token
from lark.exceptions import LarkError

from s3formal.lang.parser import _clip, _describe_expected, _lark

__all__ = ["hint_from_previous"]

# the keywords that begin a declaration, for a misspelt one (``constrant c : ...``)
_DECLARATIONS = ("spec", "const", "state", "object", "objects", "constraint")
_OPERATORS = {"AND", "OR", "NOT", "IMPLIES", "IFF", "ARROW", "DARROW"} | {
    "PLUS", "MINUS", "TIMES", "SLASH", "CARET", "CMP"
}  # fmt: skip


def hint_from_previous(text: str, tok: Token, expected: Any) -> tuple[str, int, int] | None:
    """A clearer message from the token before the unexpected one, with its position: a misspelt
    declaration keyword first on its line, or an operator whose right operand is missing (a line ending
    in ``and``). ``None`` when neither applies."""
    try:
        before = list(_lark().lex(text[: tok.start_pos or 0]))
    except LarkError:
        return None
    if not before:
        return None
    prev = before[-1]
    first_on_line = len(before) == 1 or before[-2].line != prev.line
    if prev.type == "NAME" and first_on_line and (prev.column or 1) == 1:
        close = difflib.get_close_matches(str(prev), _DECLARATIONS, n=1, cutoff=0.75)
        if close:
            msg = f"unknown keyword '{_clip(str(prev))}'; did you mean '{close[0]}'?"
            return msg, prev.line or 1, prev.column or 1
    if prev.type in _OPERATORS and (str(tok) in _DECLARATIONS or tok.line != prev.line):
        where = "at the end of the line" if tok.line != prev.line else f"before '{_clip(str(tok))}'"
        msg = f"'{prev}' is missing its right operand ({where}); expected {_describe_expected(expected)}"
        return msg, prev.line or 1, prev.column or 1
    return None
