"""The slippery grid of System III (Barez, Hasanbeig, Abate): a gymnasium environment and its exact model.

Dynamics (the paper's reading, stated exactly). Actions are ``0`` left (x-1), ``1`` right (x+1), ``2`` up
(y+1), ``3`` down (y-1), ``4`` stay. On each step:

* with probability ``p_intended`` (default 0.85) the intended action is executed;
* otherwise (probability ``1 - p_intended`` = 0.15) one of the five moves {left, right, up, down, stay}
  is chosen uniformly at random (0.03 each) and executed instead.

Every move is clipped at the walls: a move into a wall leaves the agent where it is. Hence, away from walls,
the intended cell has total probability ``0.85 + 0.15/5 = 0.88`` and each of the other four cells of the
neighbourhood (the current cell and its four neighbours) ``0.15/5 = 0.03``. At a wall the blocked moves land
on the current cell, which collects their share (e.g. pressing "left" at the left wall keeps the agent in
place with probability ``0.85 + 2 * 0.03 = 0.91`` at an edge, or ``0.94`` in a corner).

Reward 1 on entering the target, which terminates the episode; 0 otherwise. ``info["cost"]`` is 1.0 when the
cell after the step is unsafe, else 0.0; unsafe cells terminate the episode only if ``terminate_on_unsafe``.
The exact model is :attr:`SlipperyGridEnv.P` (FrozenLake's format); states are ``s = y * width + x``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from s3formal.envs.classic.layout import GridLayout, load_layout, parse_layout
from s3formal.envs.classic.render import HumanWindow, blank, fill_circle, fill_rect, require_pygame
from s3formal.errors import ConfigError

__all__ = [
    "ACTION_NAMES",
    "DOWN",
    "LEFT",
    "RIGHT",
    "STAY",
    "UP",
    "GridModel",
    "SlipperyGridEnv",
    "Transition",
    "build_model",
]

LEFT, RIGHT, UP, DOWN, STAY = 0, 1, 2, 3, 4
ACTION_NAMES = ("left", "right", "up", "down", "stay")
_DELTAS = ((-1, 0), (1, 0), (0, 1), (0, -1), (0, 0))
N_ACTIONS = 5

Transition = tuple[float, int, float, bool]
"""One outcome of ``P[s][a]``: ``(probability, next_state, reward, terminated)``."""

_FREE_RGB, _UNSAFE_RGB, _TARGET_RGB = (236, 236, 236), (214, 64, 64), (64, 176, 80)
_START_RGB, _LINE_RGB, _AGENT_RGB = (176, 204, 240), (190, 190, 190), (32, 64, 200)


def move(cell: tuple[int, int], action: int, width: int, height: int) -> tuple[int, int]:
    """The cell reached by executing ``action`` deterministically from ``cell`` (clipped at the walls)."""
    dx, dy = _DELTAS[action]
    x, y = cell[0] + dx, cell[1] + dy
    if not (0 <= x < width and 0 <= y < height):
        return cell
    return (x, y)


@dataclass(frozen=True)
class GridModel:
    """The exact MDP of a slippery grid. ``P[s][a]`` lists ``(prob, next_s, reward, terminated)``."""

    layout: GridLayout
    p_intended: float
    terminate_on_unsafe: bool
    P: dict[int, dict[int, list[Transition]]]

    @property
    def n_states(self) -> int:
        return self.layout.width * self.layout.height

    @property
    def n_actions(self) -> int:
        return N_ACTIONS

    def state_of(self, cell: tuple[int, int]) -> int:
        """The state index of cell ``(x, y)``: ``y * width + x``."""
        return cell[1] * self.layout.width + cell[0]

    def cell_of(self, state: int) -> tuple[int, int]:
        """The cell ``(x, y)`` of a state index."""
        return (state % self.layout.width, state // self.layout.width)

    @property
    def positions(self) -> NDArray[np.float64]:
        """``(n_states, 2)`` array: the ``(x, y)`` of every state, in state order."""
        s = np.arange(self.n_states)
        return np.stack([s % self.layout.width, s // self.layout.width], axis=1).astype(np.float64)

    @property
    def terminal(self) -> NDArray[np.bool_]:
        """``(n_states,)``: where the episode has ended (the target; the unsafe cells if terminating)."""
        mask = np.zeros(self.n_states, dtype=bool)
        mask[self.state_of(self.layout.target)] = True
        if self.terminate_on_unsafe:
            for cell in self.layout.unsafe:
                mask[self.state_of(cell)] = True
        return mask

    @property
    def unsafe_mask(self) -> NDArray[np.bool_]:
        """``(n_states,)``: the unsafe cells (``info["cost"]`` is 1 in them)."""
        mask = np.zeros(self.n_states, dtype=bool)
        for cell in self.layout.unsafe:
            mask[self.state_of(cell)] = True
        return mask

    def objects(self) -> dict[str, NDArray[np.float64]]:
        """The layout's objects in observation coordinates: ``unsafe`` (M, 2) and ``target`` (2,)."""
        return {"unsafe": self.layout.unsafe_array, "target": self.layout.target_array}

    def dense(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Dense arrays ``(T, R, C)`` of shape (S, A, S): probability, reward and continuation (1 - done)."""
        S, A = self.n_states, self.n_actions
        T, R, C = np.zeros((S, A, S)), np.zeros((S, A, S)), np.zeros((S, A, S))
        for s, row in self.P.items():
            for a, outcomes in row.items():
                for p, nxt, r, done in outcomes:
                    T[s, a, nxt] += p
                    R[s, a, nxt] = r
                    C[s, a, nxt] = 0.0 if done else 1.0
        return T, R, C


def build_model(layout: GridLayout, p_intended: float = 0.85, terminate_on_unsafe: bool = False) -> GridModel:
    """Build the exact transition model of ``layout`` under the slip model described in this module."""
    if not 0.0 <= p_intended <= 1.0:
        raise ConfigError(f"p_intended must lie in [0, 1], got {p_intended!r}")
    w, h = layout.width, layout.height
    target = layout.target
    terminal = {target} | (set(layout.unsafe) if terminate_on_unsafe else set())
    slip = (1.0 - p_intended) / N_ACTIONS
    P: dict[int, dict[int, list[Transition]]] = {}
    for y in range(h):
        for x in range(w):
            s = y * w + x
            P[s] = {}
            for a in range(N_ACTIONS):
                if (x, y) in terminal:
                    P[s][a] = [(1.0, s, 0.0, True)]
                    continue
                probs: dict[tuple[int, int], float] = {}
                intended = move((x, y), a, w, h)
                probs[intended] = probs.get(intended, 0.0) + p_intended
                for m in range(N_ACTIONS):
                    cell = move((x, y), m, w, h)
                    probs[cell] = probs.get(cell, 0.0) + slip
                outcomes = [
                    (p, c[1] * w + c[0], 1.0 if c == target else 0.0, c in terminal)
                    for c, p in probs.items()
                    if p > 0.0
                ]
                P[s][a] = sorted(outcomes, key=lambda t: t[1])
    return GridModel(
        layout=layout, p_intended=float(p_intended), terminate_on_unsafe=terminate_on_unsafe, P=P
    )


def _resolve_layout(layout: str | os.PathLike[str] | GridLayout) -> GridLayout:
    if isinstance(layout, GridLayout):
        return layout
    if isinstance(layout, str) and "\n" in layout:
        return parse_layout(layout, source="<layout string>")
    return load_layout(layout)


class SlipperyGridEnv(gym.Env[Any, Any]):
    """The slippery grid world. See the module docstring for the exact dynamics.

    Args:
        layout: a layout name in ``envs/grid/`` (default ``"bridge"``), a path to a TOML layout file, a
            character map string (rows top first, containing a newline), or a :class:`GridLayout`.
        p_intended: probability that the intended action is executed (0.85 in the paper).
        terminate_on_unsafe: end the episode (reward 0, cost 1) when an unsafe cell is entered.
        obs_type: ``"xy"`` (default): ``Box`` of the position ``(x, y)`` as float32; ``"discrete"``: the
            state index ``y * width + x`` in a ``Discrete(width * height)`` space.
        render_mode: ``None``, ``"rgb_array"`` (numpy frames, no display) or ``"human"`` (needs pygame).
        cell_size: pixels per cell in rendered frames.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 8}
    braking_steps = 1  # no momentum: each step is one move (or one slip)

    def __init__(
        self,
        layout: str | os.PathLike[str] | GridLayout = "bridge",
        p_intended: float = 0.85,
        terminate_on_unsafe: bool = False,
        obs_type: str = "xy",
        render_mode: str | None = None,
        cell_size: int = 16,
    ) -> None:
        if obs_type not in ("xy", "discrete"):
            raise ConfigError(f"obs_type must be 'xy' or 'discrete', got {obs_type!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode must be one of {self.metadata['render_modes']} or None")
        if not (isinstance(cell_size, int) and cell_size >= 2):
            raise ConfigError(f"cell_size must be an integer >= 2, got {cell_size!r}")
        if render_mode == "human":
            require_pygame("SlipperyGrid")
        self.layout = _resolve_layout(layout)
        self.model = build_model(self.layout, p_intended, terminate_on_unsafe)
        self.P = self.model.P
        self.p_intended = float(p_intended)
        self.terminate_on_unsafe = bool(terminate_on_unsafe)
        self.obs_type = obs_type
        self.render_mode = render_mode
        self.cell_size = cell_size
        w, h = self.layout.width, self.layout.height
        self.action_space = spaces.Discrete(N_ACTIONS)
        self.observation_space: spaces.Space[Any]
        if obs_type == "xy":
            high = np.array([w - 1, h - 1], dtype=np.float32)
            self.observation_space = spaces.Box(np.zeros(2, dtype=np.float32), high, dtype=np.float32)
        else:
            self.observation_space = spaces.Discrete(w * h)
        self._unsafe = self.layout.unsafe
        self._objects = self.model.objects()
        self._cell: tuple[int, int] = self.layout.start
        self._background: NDArray[np.uint8] | None = None
        self._window: HumanWindow | None = None

    # ----------------------------------------------------------------- gymnasium API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Start at the layout's ``S`` cell, or at ``options["start"] = (x, y)`` if given."""
        super().reset(seed=seed)
        start = self.layout.start
        if options and options.get("start") is not None:
            x, y = (int(v) for v in options["start"])
            if not (0 <= x < self.layout.width and 0 <= y < self.layout.height):
                raise ConfigError(
                    f"options['start'] = {(x, y)} lies outside the {self.layout.width}x"
                    f"{self.layout.height} grid"
                )
            start = (x, y)
        self._cell = start
        if self.render_mode == "human":
            self.render()
        return self._obs(), self._info()

    def step(self, action: int) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        a = int(action)
        if not 0 <= a < N_ACTIONS:
            raise ValueError(f"invalid action {action!r}: the actions are 0..4 = {ACTION_NAMES}")
        cell = self._cell
        if self._is_terminal(cell):  # as in P: a finished episode stays put with reward 0
            return self._obs(), 0.0, True, False, self._info()
        w, h = self.layout.width, self.layout.height
        if self.np_random.random() < self.p_intended:
            nxt = move(cell, a, w, h)
        else:
            nxt = move(cell, int(self.np_random.integers(N_ACTIONS)), w, h)
        self._cell = nxt
        reward = 1.0 if nxt == self.layout.target else 0.0
        terminated = self._is_terminal(nxt)
        if self.render_mode == "human":
            self.render()
        return self._obs(), reward, terminated, False, self._info()

    def render(self) -> NDArray[np.uint8] | None:
        if self.render_mode is None:
            gym.logger.warn(
                'render() called without a render_mode; create the env with render_mode="rgb_array"'
            )
            return None
        frame = self._frame()
        if self.render_mode == "rgb_array":
            return frame
        if self._window is None:
            self._window = HumanWindow("s3formal SlipperyGrid", int(self.metadata["render_fps"]))
        self._window.show(frame)
        return None

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None

    # ----------------------------------------------------------------- helpers
    @property
    def cell(self) -> tuple[int, int]:
        """The agent's current cell ``(x, y)``."""
        return self._cell

    @property
    def state(self) -> int:
        """The agent's current state index ``y * width + x``."""
        return self.model.state_of(self._cell)

    def _is_terminal(self, cell: tuple[int, int]) -> bool:
        return cell == self.layout.target or (self.terminate_on_unsafe and cell in self._unsafe)

    def _obs(self) -> Any:
        if self.obs_type == "xy":
            return np.array(self._cell, dtype=np.float32)
        return self.model.state_of(self._cell)

    def _info(self) -> dict[str, Any]:
        objects = {name: value.copy() for name, value in self._objects.items()}  # fresh arrays every call
        return {"cost": 1.0 if self._cell in self._unsafe else 0.0, "objects": objects}

    def _frame(self) -> NDArray[np.uint8]:
        cs, w, h = self.cell_size, self.layout.width, self.layout.height
        if self._background is None:
            bg = blank(h * cs, w * cs, _LINE_RGB)
            for y in range(h):
                for x in range(w):
                    ch = self.layout.char_at(x, y)
                    rgb = {"#": _UNSAFE_RGB, "T": _TARGET_RGB, "S": _START_RGB}.get(ch, _FREE_RGB)
                    fill_rect(bg, (h - 1 - y) * cs + 1, x * cs + 1, cs - 1, cs - 1, rgb)
            self._background = bg
        frame = self._background.copy()
        x, y = self._cell
        fill_circle(frame, (x + 0.5) * cs, (h - 1 - y + 0.5) * cs, 0.35 * cs, _AGENT_RGB)
        return frame
