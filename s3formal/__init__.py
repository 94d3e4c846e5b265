"""s3formal: first-order safety constraints for reinforcement learning (System III).

The language front end is pure Python and imported eagerly; everything that needs torch is imported on
first use, so that tools like ``s3formal check`` start fast. ``import s3formal`` also makes
``gymnasium.make("s3formal/...")`` work, registering the ids when gymnasium is imported (s3formal._gym).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from s3formal import _gym
from s3formal.errors import ConfigError, InputError, S3FormalError, SolverError, SpecError
from s3formal.lang.resolve import Spec, load_spec, parse_spec

__version__ = "0.1.0"

_gym.install()

if TYPE_CHECKING:
    from s3formal.eval.evaluator import CompiledSpec, Evaluation

__all__ = [
    "CompiledSpec",
    "ConfigError",
    "Evaluation",
    "InputError",
    "S3FormalError",
    "SolverError",
    "Spec",
    "SpecError",
    "load_spec",
    "parse_spec",
]


def __getattr__(name: str) -> Any:
    if name in ("CompiledSpec", "Evaluation"):
        from s3formal.eval import evaluator

        return getattr(evaluator, name)
    raise AttributeError(f"module 's3formal' has no attribute {name!r}")
