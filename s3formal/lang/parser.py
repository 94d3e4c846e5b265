"""Parse ``.s3`` text into the IR (:mod:`s3formal.lang.ir`).

The grammar is ``grammar.lark`` beside this file, parsed by lark's LALR(1) parser with the parse actions
below run at each reduction. That builds the IR without recursion, so parentheses can nest arbitrarily
deep; the IR itself is limited to :data:`MAX_DEPTH` levels so that every later pass (which walks it
recursively) is safe. All errors are :class:`~s3formal.errors.SpecError` with a line, column and caret.
"""

from __future__ import annotations

import math
import re
from functools import lru_cache
from importlib import resources
from typing import Any

from lark import Lark, Token, Transformer
from lark.exceptions import LarkError, UnexpectedCharacters, UnexpectedEOF, UnexpectedToken

from s3formal.errors import SpecError
from s3formal.fmt import did_you_mean
from s3formal.lang import ir

MAX_DEPTH = 200
"""Deepest nesting of operators the IR may have (parentheses alone do not count)."""

KEYWORDS = frozenset(
    (
        "spec const state object objects constraint forall exists in and or not implies iff true false "
        "inf obs norm abs min max dot"
    ).split()
)

_TYPE_RE = re.compile(r"vec([1-9][0-9]*)")

_DESCRIBE = {
    "NAME": "a name",
    "INT": "an integer",
    "NUMBER": "a number",
    "CMP": "a comparison (<=, <, >=, >)",
    "EQOP": "'=='",
    "LSQB": "'['",
    "RSQB": "']'",
    "LPAR": "'('",
    "RPAR": "')'",
    "COMMA": "','",
    "COLON": "':'",
    "EQUAL": "'='",
    "PLUS": "'+'",
    "MINUS": "'-'",
    "TIMES": "'*'",
    "SLASH": "'/'",
    "CARET": "'^'",
    "ARROW": "'->'",
    "DARROW": "'<->'",
    "$END": "end of input",
}
_DECL_STARTS = {"SPEC", "CONST", "STATE", "OBJECT", "OBJECTS", "CONSTRAINT"}


def _describe_terminal(name: str) -> str:
    if name in _DESCRIBE:
        return _DESCRIBE[name]
    if name.isupper() and name.lower() in KEYWORDS:
        return f"'{name.lower()}'"
    return name


_ARITH = {"PLUS", "MINUS", "TIMES", "SLASH", "CARET", "LSQB"}
_EXPR_START = {"NAME", "NUMBER", "INT", "INF", "LSQB", "LPAR", "MINUS", "NORM", "ABS", "MIN", "MAX", "DOT"}
_LOGIC = {"AND", "OR", "IMPLIES", "ARROW", "IFF", "DARROW"}


def _describe_expected(expected: set[str] | frozenset[str]) -> str:
    """Group lark's expected terminals into the few phrases a user thinks in."""
    names = set(expected)
    words: list[str] = []
    if {"NAME", "NUMBER"} <= names:
        words.append("an expression" if not names & {"NOT", "TRUE", "FORALL"} else "a formula")
        names -= _EXPR_START | {"NOT", "TRUE", "FALSE", "FORALL", "EXISTS"}
    if "CMP" in names:
        words.append("a comparison (<=, <, >=, >)")
        names -= {"CMP", "EQOP"}
    if len(names & _ARITH) >= 3:
        words.append("an arithmetic operator")
        names -= _ARITH
    if len(names & _LOGIC) >= 3:
        words.append("a connective (and, or, ->, <->)")
        names -= _LOGIC
    if names & _DECL_STARTS:
        names -= _DECL_STARTS | {"$END"}
        words.append("a declaration")
    words += sorted(_describe_terminal(n) for n in names)
    if len(words) > 6:
        words = words[:6] + ["..."]
    return ", ".join(words) if len(words) < 3 else ", ".join(words[:-1]) + " or " + words[-1]


@lru_cache(maxsize=1)
def _lark() -> Lark:
    grammar = resources.files("s3formal.lang").joinpath("grammar.lark").read_text(encoding="utf-8")
    return Lark(grammar, parser="lalr", lexer="contextual", maybe_placeholders=False, transformer=_Actions())


def _sp(tok: Token) -> ir.Span:
    return ir.Span(tok.line or 0, tok.column or 0)


class _Failure(Exception):
    """Raised by a parse action; :func:`parse` turns it into a :class:`SpecError` with file and caret."""

    def __init__(self, message: str, span: ir.Span) -> None:
        super().__init__(message)
        self.message = message
        self.span = span


def _depth(n: Any) -> int:
    return getattr(n, "_depth", 1)


def _node(n: Any, *children: Any) -> Any:
    """Record the nesting depth of a new node (a plain attribute: no part of equality or hashing)."""
    depth = 1 + max((_depth(c) for c in children), default=0)
    if depth > MAX_DEPTH:
        raise _Failure(f"formula nested too deeply (more than {MAX_DEPTH} levels of operators)", n.span)
    if depth > 1:
        object.__setattr__(n, "_depth", depth)
    return n


def _ident(tok: Token) -> str:
    """A NAME token used as an identifier; reserved words are rejected here (the contextual lexer
    lets a keyword through as a NAME where no keyword could follow)."""
    word = str(tok)
    if word in KEYWORDS:
        raise _Failure(f"'{word}' is a reserved word and cannot be used as a name", _sp(tok))
    return word


def _number_value(tok: Token) -> float:
    try:
        value = float(int(tok)) if tok.type == "INT" else float(tok)
    except (OverflowError, ValueError):
        value = math.inf
    if math.isinf(value):
        raise _Failure(f"number {_clip(str(tok))} is too large", _sp(tok))
    return value


def _int(tok: Token, what: str) -> int:
    if len(tok) > 18:
        raise _Failure(f"{what} {_clip(str(tok))} is too large", _sp(tok))
    return int(tok)


def _type(tok: Token) -> ir.Type:
    if tok == "real":
        return ir.REAL
    m = _TYPE_RE.fullmatch(str(tok))
    if m is None or len(m.group(1)) > 6:
        raise _Failure(f"unknown type '{_clip(str(tok))}': expected 'real' or 'vecK' (K >= 1)", _sp(tok))
    return ir.Type(int(m.group(1)))


class _Actions(Transformer[Any, Any]):
    """Parse actions, run by the LALR parser at each reduction: each turns one rule's children into IR.

    Stateless, so one parser serves every call.
    """

    # -- declarations -------------------------------------------------------------------------------------
    def start(self, c: list[Any]) -> ir.Module:
        name = None
        decls = []
        for d in c:
            if isinstance(d, tuple):
                name = d[1]
            else:
                decls.append(d)
        return ir.Module(name, tuple(decls), ir.Span(1, 1))

    def header(self, c: list[Any]) -> tuple[str, str]:
        return ("header", _ident(c[1]))

    def const_decl(self, c: list[Any]) -> ir.ConstDecl:
        return ir.ConstDecl(_ident(c[1]), c[2], _sp(c[0]))

    def state_scalar(self, c: list[Any]) -> ir.StateDecl:
        bounds = c[4] if len(c) > 4 else None
        return ir.StateDecl(_ident(c[1]), _int(c[3], "index"), None, bounds, _sp(c[0]))

    def state_vector(self, c: list[Any]) -> ir.StateDecl:
        start, stop = _int(c[3], "index"), _int(c[4], "index")
        if stop <= start:
            raise _Failure(f"empty observation slice obs[{start}:{stop}]: need {start} < {stop}", _sp(c[4]))
        bounds = c[5] if len(c) > 5 else None
        return ir.StateDecl(_ident(c[1]), start, stop, bounds, _sp(c[0]))

    def object_decl(self, c: list[Any]) -> ir.ObjectDecl:
        bounds = c[3] if len(c) > 3 else None
        return ir.ObjectDecl(_ident(c[1]), _type(c[2]), bounds, _sp(c[0]))

    def objects_decl(self, c: list[Any]) -> ir.ObjectSetDecl:
        count = None if c[3].type == "TIMES" else _int(c[3], "count")
        bounds = c[4] if len(c) > 4 else None
        return ir.ObjectSetDecl(_ident(c[1]), _type(c[2]), count, bounds, _sp(c[0]))

    def constraint_decl(self, c: list[Any]) -> ir.ConstraintDecl:
        return ir.ConstraintDecl(_ident(c[1]), c[2], _sp(c[0]))

    def bounds(self, c: list[Any]) -> ir.Bounds:
        return ir.Bounds(c[1], c[2], _sp(c[0]))

    # -- formulas -----------------------------------------------------------------------------------------
    def iff(self, c: list[Any]) -> ir.Iff:
        return _node(ir.Iff(c[0], c[2], c[0].span), c[0], c[2])

    def implies(self, c: list[Any]) -> ir.Implies:
        return _node(ir.Implies(c[0], c[2], c[0].span), c[0], c[2])

    def or_(self, c: list[Any]) -> ir.Or:
        args = c[0::2]
        return _node(ir.Or(tuple(args), args[0].span), *args)

    def and_(self, c: list[Any]) -> ir.And:
        args = c[0::2]
        return _node(ir.And(tuple(args), args[0].span), *args)

    def not_(self, c: list[Any]) -> ir.Not:
        return _node(ir.Not(c[1], _sp(c[0])), c[1])

    def true(self, c: list[Any]) -> ir.BoolConst:
        return ir.BoolConst(True, _sp(c[0]))

    def false(self, c: list[Any]) -> ir.BoolConst:
        return ir.BoolConst(False, _sp(c[0]))

    def quantifier(self, c: list[Any]) -> ir.Quant:
        q = ir.Quant(c[0] == "forall", _ident(c[1]), _ident(c[3]), c[4], _sp(c[0]), _sp(c[1]), _sp(c[3]))
        return _node(q, c[4])

    def comparison(self, c: list[Any]) -> ir.Compare:
        args, ops = c[0::2], [str(t) for t in c[1::2]]
        up = {"<", "<="}
        for tok in c[3::2]:
            if (str(tok) in up) != (ops[0] in up):
                raise _Failure(
                    f"a comparison chain must point one way: '{ops[0]}' and '{tok}' are mixed", _sp(tok)
                )
        return _node(ir.Compare(tuple(ops), tuple(args), args[0].span), *args)

    def equality(self, c: list[Any]) -> ir.Compare:
        raise _Failure(
            f"'{c[1]}' is not allowed between reals (floating-point equality is fragile); "
            "write abs(a - b) <= tol for a small tolerance tol",
            _sp(c[1]),
        )

    # -- expressions --------------------------------------------------------------------------------------
    def binop(self, c: list[Any]) -> ir.BinOp:
        return _node(ir.BinOp(str(c[1]), c[0], c[2], c[0].span), c[0], c[2])

    def neg(self, c: list[Any]) -> ir.Neg:
        return _node(ir.Neg(c[1], _sp(c[0])), c[1])

    def power(self, c: list[Any]) -> ir.Pow:
        exp = c[2]
        if not (isinstance(exp, ir.Num) and exp.integer):
            span = getattr(exp, "span", None) or _sp(c[1])
            raise _Failure("the exponent of '^' must be a non-negative integer literal (such as 2)", span)
        if exp.value > 64:
            raise _Failure(f"exponent {int(exp.value)} is too large (at most 64)", exp.span)
        return _node(ir.Pow(c[0], int(exp.value), c[0].span), c[0])

    def index(self, c: list[Any]) -> ir.Index:
        return _node(ir.Index(c[0], _int(c[2], "index"), c[0].span), c[0])

    def number(self, c: list[Any]) -> ir.Num:
        return ir.Num(_number_value(c[0]), c[0].type == "INT", _sp(c[0]))

    def inf(self, c: list[Any]) -> ir.Inf:
        return ir.Inf(_sp(c[0]))

    def name(self, c: list[Any]) -> ir.Name:
        return ir.Name(_ident(c[0]), _sp(c[0]))

    def vector(self, c: list[Any]) -> ir.Vector:
        items = [x for x in c if not isinstance(x, Token)]
        return _node(ir.Vector(tuple(items), _sp(c[0])), *items)

    def call(self, c: list[Any]) -> ir.Call:
        args = tuple(c[1:])
        return _node(ir.Call(str(c[0]), args, _sp(c[0])), *args)


def _source_line(text: str, line: int) -> str:
    lines = text.splitlines()
    return lines[line - 1] if 0 < line <= len(lines) else ""


def _convert_error(err: LarkError, filename: str, text: str) -> SpecError:
    if isinstance(err, UnexpectedToken):
        tok = err.token
        if tok.type == "$END":
            line, col = _end_position(text)
            msg = f"unexpected end of input; expected {_describe_expected(err.expected)}"
            return SpecError(msg, filename, line, col, _source_line(text, line))
        line, col = tok.line or 1, tok.column or 1
        word = str(tok)
        from s3formal.lang.hints import hint_from_previous  # the error path only

        hint = hint_from_previous(text, tok, err.expected)
        if hint is not None:
            msg, line, col = hint
        elif word in KEYWORDS and "NAME" in err.expected:
            msg = f"'{word}' is a reserved word and cannot be used as a name"
        elif tok.type in ("IFF", "DARROW"):
            msg = f"'{word}' does not chain: put parentheses around one side"
        elif tok.type == "EQUAL" and "CMP" in err.expected:
            msg = "unexpected '='; comparisons are <=, <, >=, >, and equality is written abs(a - b) <= tol"
        elif tok.type in ("INT", "NUMBER") and "INT" in err.expected:
            msg = f"expected an integer literal, got '{word}'"
        else:
            msg = f"unexpected '{_clip(word)}'; expected {_describe_expected(err.expected)}"
            if tok.type == "NAME":  # a misspelt keyword where one was expected: 'stat v = obs[0]'
                words = [e.lower() for e in err.expected if e.lower() in KEYWORDS]
                msg += did_you_mean(word, words, cutoff=0.75)
        return SpecError(msg, filename, line, col, _source_line(text, line))
    if isinstance(err, UnexpectedCharacters):
        line, col = err.line, err.column
        pos = err.pos_in_stream if err.pos_in_stream is not None else -1
        ch = text[pos] if 0 <= pos < len(text) else ""
        allowed = set(err.allowed or ())
        if ch == "=" and "CMP" in allowed:
            msg = "unexpected '='; comparisons are <=, <, >=, >, and equality is written abs(a - b) <= tol"
        elif ch.isdigit():
            msg = f"unexpected number; expected {_describe_expected(allowed)}"
        elif allowed:
            msg = f"unexpected character {ch!r}; expected {_describe_expected(allowed)}"
        else:
            msg = f"unexpected character {ch!r}"
        return SpecError(msg, filename, line, col, _source_line(text, line))
    if isinstance(err, UnexpectedEOF):
        line, col = _end_position(text)
        return SpecError("unexpected end of input", filename, line, col, _source_line(text, line))
    return SpecError(f"could not parse: {err}", filename, 1, 1, _source_line(text, 1))


def _clip(word: str) -> str:
    return word if len(word) <= 40 else word[:37] + "..."


def _end_position(text: str) -> tuple[int, int]:
    lines = text.splitlines() or [""]
    # the last non-empty line, one past its end
    for i in range(len(lines) - 1, -1, -1):
        if lines[i].strip():
            return i + 1, len(lines[i]) + 1
    return 1, 1


def parse(text: str, filename: str = "<spec>") -> ir.Module:
    """Parse spec text into a :class:`~s3formal.lang.ir.Module` (no name or type checks yet)."""
    if "\x00" in text:
        pos = text.index("\x00")
        line = text.count("\n", 0, pos) + 1
        col = pos - (text.rfind("\n", 0, pos) + 1) + 1
        raise SpecError("unexpected NUL character", filename, line, col, _source_line(text, line))
    try:
        module = _lark().parse(text)
    except _Failure as fail:
        line = fail.span.line
        raise SpecError(fail.message, filename, line, fail.span.col, _source_line(text, line)) from None
    except LarkError as err:
        raise _convert_error(err, filename, text) from None
    assert isinstance(module, ir.Module)
    return module
