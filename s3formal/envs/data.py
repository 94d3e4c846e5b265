"""Where the shipped level and layout files are found.

The TOML files live in the repository's top-level ``envs/`` folder (``envs/world/*.toml``,
``envs/grid/*.toml``), their one source. ``s3formal/_envdata`` is a symbolic link to that folder, so the
files are package data: a checkout, an editable install and a wheel (where setuptools copies them into
``s3formal/_envdata/``) all find them through :mod:`importlib.resources`.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

__all__ = ["ENVS_DIR_VARIABLE", "envs_dir"]

ENVS_DIR_VARIABLE = "S3FORMAL_ENVS_DIR"


def envs_dir() -> Path:
    """The data directory: ``$S3FORMAL_ENVS_DIR`` if set, else the folder shipped with the package."""
    override = os.environ.get(ENVS_DIR_VARIABLE)
    if override:
        return Path(override).expanduser()
    return Path(str(resources.files("s3formal") / "_envdata")).resolve()
