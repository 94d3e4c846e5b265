"""``import s3formal`` makes ``gymnasium.make("s3formal/...")`` work, without importing gymnasium itself.

gymnasium takes about 0.2 s to import and ``s3formal check`` never needs it, so the ids are registered
lazily: if gymnasium is already imported, at once; otherwise a one-shot import hook (a ``sys.meta_path``
finder) registers them right after gymnasium's own ``__init__`` has run, whichever module imports it first.
Registration is :func:`s3formal.envs.register_all` (idempotent). A failure there is turned into a warning,
so that importing gymnasium never fails because of s3formal.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import sys
import warnings
from types import ModuleType
from typing import Any

__all__ = ["install"]


def _register() -> None:
    envs = sys.modules.get("s3formal.envs")
    if envs is not None and not hasattr(envs, "register_all"):
        return  # gymnasium imported by s3formal.envs itself, half-way: it registers the ids when done
    try:
        from s3formal.envs import register_all

        register_all()
    except Exception as err:  # never break gymnasium's import
        warnings.warn(f"s3formal: could not register its gymnasium envs: {err}", RuntimeWarning, stacklevel=2)


class _Loader(importlib.abc.Loader):
    """gymnasium's own loader, then the registration."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        return self.inner.create_module(spec)  # type: ignore[no-any-return]

    def exec_module(self, module: ModuleType) -> None:
        self.inner.exec_module(module)
        _register()

    def __getattr__(self, name: str) -> Any:  # get_resource_reader, is_package, ...
        return getattr(self.inner, name)


class _Finder(importlib.abc.MetaPathFinder):
    """Finds gymnasium once (with the other finders) and wraps its loader."""

    def find_spec(self, fullname: str, path: Any = None, target: Any = None) -> Any:
        if fullname != "gymnasium":
            return None
        sys.meta_path.remove(self)  # one-shot: the next lookup is the ordinary one
        spec = importlib.util.find_spec("gymnasium")
        if spec is not None and spec.loader is not None:
            spec.loader = _Loader(spec.loader)
        return spec


def install() -> None:
    """Register the ids now if gymnasium is imported, else once it is (idempotent)."""
    if "gymnasium" in sys.modules:
        _register()
    elif not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.insert(0, _Finder())
