"""The one exception hierarchy of s3formal.

Every error that s3formal raises on purpose derives from :class:`S3FormalError`; the CLI turns them into
clear messages and exit codes and never shows a traceback for them.
"""

from __future__ import annotations

from dataclasses import dataclass


class S3FormalError(Exception):
    """Base class of every error s3formal raises on purpose."""


class ConfigError(S3FormalError):
    """A configuration file or option is invalid; the message names the field. ``field`` and ``detail``,
    when given, are the field's name and the message without it, for a caller that reports the error under
    its own name for the field (System III's ``constraint_reward`` for a reward's ``mode``)."""

    def __init__(self, message: str, field: str | None = None, detail: str | None = None) -> None:
        super().__init__(message)
        self.field, self.detail = field, detail


@dataclass(frozen=True)
class SourcePos:
    """A 1-based line and column in a spec file, with the source line for the caret display."""

    line: int
    col: int
    source_line: str = ""


class SpecError(S3FormalError):
    """A spec could not be read: a syntax, name or type error at a position in the source.

    ``str(err)`` is ``FILE:LINE:COL: error: MESSAGE`` followed by the source line and a caret.
    """

    def __init__(self, message: str, filename: str, line: int, col: int, source_line: str = "") -> None:
        self.message = message
        self.filename = filename
        self.line = line
        self.col = col
        self.source_line = source_line
        super().__init__(self.render())

    def render(self) -> str:
        head = f"{self.filename}:{self.line}:{self.col}: error: {self.message}"
        if not self.source_line:
            return head
        shown = self.source_line.expandtabs(1)
        if len(shown) > 200:  # keep the caret usable on giant lines
            start = max(0, self.col - 100)
            shown = ("..." if start else "") + shown[start : start + 200]
            caret_col = self.col - start + (3 if start else 0)
        else:
            caret_col = self.col
        return f"{head}\n    {shown}\n    {' ' * (caret_col - 1)}^"


class DataFileError(ConfigError):
    """A data file (a world level, a grid layout) is missing, unreadable or malformed.

    The message names the file and, where there is one, the field: ``SOURCE: field 'FIELD': PROBLEM``.
    """

    def __init__(self, source: str, field_name: str | None, problem: str) -> None:
        self.source = source
        self.problem = problem
        where = f"{source}: field '{field_name}'" if field_name else source
        super().__init__(f"{where}: {problem}", field=field_name, detail=problem)


class InputError(S3FormalError):
    """An input record (a state, a layout) does not fit the spec: missing object, wrong shape, ..."""


class ValueShapeError(InputError):
    """A JSON value is not the number or list of numbers that was expected."""


class SolverError(S3FormalError):
    """A backend solver failed in a way s3formal could not recover from."""


class UnknownNode(S3FormalError):
    """A pass over the IR met a node type it has no rule for (a bug in s3formal, never a user error)."""


class NormalFormTooLarge(S3FormalError):
    """A normal form (DNF, CNF) would exceed its size limit; the message names the limit."""
