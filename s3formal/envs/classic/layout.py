"""Grid layouts as data: TOML files with a character map, read with :mod:`tomllib`.

A layout file looks like this (see ``envs/grid/bridge.toml``)::

    name = "bridge"                  # optional, defaults to the file's stem
    description = "..."              # optional
    map = '''
    ..T..
    .###.
    S....
    '''

``map`` is a multi-line string (or a list of strings), one row per line, **top row first**, every row of
the same length. Characters: ``S`` the start cell (exactly one), ``T`` the target (exactly one), ``#`` an
unsafe cell, ``.`` a free cell. Blank lines at the start and end of the string are ignored.

Coordinates: ``x`` is the column (0 at the left), ``y`` the row counted **from the bottom** (0 at the
bottom row), so the last line of the map is ``y = 0`` and the action "up" increases ``y``.

Where layouts are found: a bare name such as ``"bridge"`` is looked up as ``<envs dir>/grid/<name>.toml``,
where ``<envs dir>`` is the environment variable ``S3FORMAL_ENVS_DIR`` if it is set and otherwise the data
shipped with the package (the repository's ``envs/`` folder; see :mod:`s3formal.envs.data`). A string
containing a path separator or ending in ``.toml`` (or a :class:`pathlib.Path`) is read as a file path.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from s3formal.envs.data import ENVS_DIR_VARIABLE, envs_dir
from s3formal.errors import DataFileError

__all__ = [
    "ENVS_DIR_VARIABLE",
    "GridLayout",
    "LayoutError",
    "envs_dir",
    "layout_path",
    "load_layout",
    "parse_layout",
]

FREE, UNSAFE, START, TARGET = ".", "#", "S", "T"
_LEGEND = {FREE: "free", UNSAFE: "unsafe", START: "start", TARGET: "target"}
_KNOWN_KEYS = {"name", "description", "map"}


LayoutError = DataFileError
"""A grid layout file is missing, unreadable or malformed (the one :class:`DataFileError`)."""


@dataclass(frozen=True)
class GridLayout:
    """A parsed grid: its size, start, target and unsafe cells, all as ``(x, y)`` integer cells."""

    name: str
    width: int
    height: int
    start: tuple[int, int]
    target: tuple[int, int]
    unsafe: frozenset[tuple[int, int]]
    description: str = ""
    source: str = field(default="<string>", compare=False)

    @property
    def unsafe_array(self) -> NDArray[np.float64]:
        """The unsafe cells as an ``(M, 2)`` float array of ``(x, y)``, sorted by ``(y, x)``."""
        cells = sorted(self.unsafe, key=lambda c: (c[1], c[0]))
        return np.array(cells, dtype=np.float64).reshape(-1, 2)

    @property
    def target_array(self) -> NDArray[np.float64]:
        """The target cell as a ``(2,)`` float array ``(x, y)``."""
        return np.array(self.target, dtype=np.float64)

    def char_at(self, x: int, y: int) -> str:
        """The map character of cell ``(x, y)``."""
        if (x, y) == self.start:
            return START
        if (x, y) == self.target:
            return TARGET
        return UNSAFE if (x, y) in self.unsafe else FREE

    def to_map(self) -> str:
        """The character map, top row first (the inverse of :func:`parse_layout`)."""
        rows = ["".join(self.char_at(x, y) for x in range(self.width)) for y in reversed(range(self.height))]
        return "\n".join(rows)


def layout_path(name_or_path: str | os.PathLike[str]) -> Path:
    """Resolve a layout name (``"bridge"``) or a file path to the path of its TOML file."""
    if isinstance(name_or_path, os.PathLike):
        return Path(name_or_path)
    text = str(name_or_path)
    if text.endswith(".toml") or os.sep in text or "/" in text:
        return Path(text).expanduser()
    return envs_dir() / "grid" / f"{text}.toml"


def load_layout(name_or_path: str | os.PathLike[str]) -> GridLayout:
    """Read and validate a layout file; on any problem raise :class:`LayoutError` naming file and field."""
    path = layout_path(name_or_path)
    source = str(path)
    if not path.is_file():
        hint = ""
        if not isinstance(name_or_path, os.PathLike) and path.parent == envs_dir() / "grid":
            hint = f" (looked up in {path.parent}; set {ENVS_DIR_VARIABLE} to use another data directory)"
        raise LayoutError(source, None, f"layout file not found{hint}")
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise LayoutError(source, None, f"not valid TOML: {exc}") from exc
    except OSError as exc:
        raise LayoutError(source, None, f"cannot read the file: {exc}") from exc
    return parse_layout(data, source=source, default_name=path.stem)


def parse_layout(
    data: dict[str, object] | str, *, source: str = "<string>", default_name: str = "layout"
) -> GridLayout:
    """Validate a layout given as the parsed TOML table, or directly as a character map string."""
    if isinstance(data, str):
        data = {"map": data}
    unknown = sorted(set(data) - _KNOWN_KEYS)
    if unknown:
        raise LayoutError(source, unknown[0], f"unknown field; the known fields are {sorted(_KNOWN_KEYS)}")
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise LayoutError(source, "name", f"must be a non-empty string, got {name!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise LayoutError(source, "description", f"must be a string, got {type(description).__name__}")
    rows = _map_rows(data, source)
    width = len(rows[0])
    for i, row in enumerate(rows):
        if len(row) != width:
            raise LayoutError(
                source, "map", f"row {i + 1} (counted from the top) has {len(row)} cells, expected {width}"
            )
        bad = sorted(set(row) - set(_LEGEND))
        if bad:
            legend = ", ".join(f"'{c}' {m}" for c, m in _LEGEND.items())
            raise LayoutError(
                source,
                "map",
                f"row {i + 1} (counted from the top) has unknown character {bad[0]!r}; use {legend}",
            )
    height = len(rows)
    cells: dict[str, list[tuple[int, int]]] = {c: [] for c in _LEGEND}
    for i, row in enumerate(rows):
        y = height - 1 - i
        for x, ch in enumerate(row):
            cells[ch].append((x, y))
    for ch in (START, TARGET):
        if len(cells[ch]) != 1:
            raise LayoutError(
                source, "map", f"needs exactly one '{ch}' ({_LEGEND[ch]} cell), found {len(cells[ch])}"
            )
    return GridLayout(
        name=name,
        width=width,
        height=height,
        start=cells[START][0],
        target=cells[TARGET][0],
        unsafe=frozenset(cells[UNSAFE]),
        description=description,
        source=source,
    )


def _map_rows(data: dict[str, object], source: str) -> list[str]:
    if "map" not in data:
        raise LayoutError(source, "map", "missing: a layout needs a character map (rows top to bottom)")
    raw = data["map"]
    if isinstance(raw, str):
        lines = [line.strip() for line in raw.splitlines()]
        while lines and not lines[0]:
            lines.pop(0)
        while lines and not lines[-1]:
            lines.pop()
        if any(not line for line in lines):
            raise LayoutError(source, "map", "has a blank line between rows")
    elif isinstance(raw, list) and all(isinstance(r, str) for r in raw):
        lines = [r.strip() for r in raw]
    else:
        raise LayoutError(source, "map", f"must be a multi-line string or a list of strings, got {raw!r:.60}")
    if not lines or not lines[0]:
        raise LayoutError(source, "map", "is empty")
    return lines
