"""Small text helpers shared by the command-line output: plurals and numbers a person reads."""

from __future__ import annotations

import difflib
from collections.abc import Iterable

__all__ = ["count", "did_you_mean", "layout", "number", "unknown_env"]


def count(n: int, word: str, plural: str | None = None) -> str:
    """``"1 seed"``, ``"2 seeds"``: ``n`` and ``word`` in the singular or the plural (``word + "s"``)."""
    return f"{n} {word if n == 1 else (plural or word + 's')}"


def number(x: float) -> str:
    """A float as a person reads it: at most 6 significant digits (``%.6g``: ``5.83871``, ``0.1``,
    ``1e-07``), an integer-valued float without ``.0`` (``3``)."""
    if x != x or x in (float("inf"), float("-inf")):
        return str(x)
    return f"{x:.6g}"


def _value(v: object) -> str:
    if isinstance(v, bool) or not isinstance(v, int | float | list | tuple):
        return str(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return number(float(v))


def layout(objects: dict[str, object]) -> str:
    """``wall = 5.83871, hazards = [[1, 0], [0, 1]]``: a witness layout for a message (%.6g numbers; the
    JSON witness keeps the exact values)."""
    return ", ".join(f"{name} = {_value(v)}" for name, v in objects.items())


def did_you_mean(word: str, options: Iterable[str], cutoff: float = 0.6) -> str:
    """``"; did you mean 'x'?"`` for the option closest to a misspelt ``word``, or ``""`` if none is
    (``difflib``'s similarity ratio at least ``cutoff``)."""
    close = difflib.get_close_matches(word, list(options), n=1, cutoff=cutoff)
    return f"; did you mean '{close[0]}'?" if close else ""


def unknown_env(env_id: str) -> str | None:
    """Why gymnasium cannot make ``env_id``, in its own words (with its "Did you mean" suggestion and the
    versions it has), or ``None`` if it can (registered, or ``module:Id`` whose module registers it).
    Imports gymnasium (and registers s3formal's ids)."""
    import gymnasium as gym

    import s3formal.envs  # noqa: F401  (registers the s3formal/ ids)

    if env_id in gym.registry:
        return None
    try:
        gym.spec(env_id)  # "module:Id-v0" imports the module that registers it
    except gym.error.Error as err:
        return f"{env_id!r} is not a registered gymnasium environment: {err}"
    except ImportError as err:
        return f"{env_id!r}: cannot import the module that registers it: {err}"
    return None
