"""Gymnasium environments of s3formal, registered under the ``s3formal/`` namespace.

``import s3formal.envs`` registers every id (see docs/env-classic.md and docs/env-worlds.md), so
``gymnasium.make("s3formal/SlipperyGrid-v0")`` works after it, as does
``gymnasium.make("s3formal.envs:s3formal/SlipperyGrid-v0")`` without an import.
"""

from __future__ import annotations

from s3formal.envs import classic as _classic
from s3formal.envs import toy as _toy


def register_all() -> None:
    """Register every s3formal environment id (idempotent)."""
    _classic.register()
    _toy.register()
    try:
        from s3formal.envs import world as _world
    except ImportError:  # pragma: no cover - the worlds package is optional in partial installs
        return
    _world.register()


register_all()
