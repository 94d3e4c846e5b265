"""Where the moving objects will be: constant-velocity extrapolation of consecutive layouts.

A look-ahead filter or the safety layer acts *before* the step, on the layout ``L_t`` of the current state
(``info["objects"]`` of the last step), and predicts the robot's states ``s_{t+1}, ..., s_{t+H}``. Moving
objects (the worlds' gremlins) will not stay where ``L_t`` has them. :class:`LayoutMotion` estimates each
object's velocity from the last two layouts of the same episode, ``v_t = L_t - L_{t-1}`` (zero on the
first step of an episode, and for sets whose size changed), and :func:`horizon_layouts` scores the
``h``-th predicted state against ``L_t + h v_t``. With ``lookahead_motion = "static"`` every predicted
state is scored against ``L_t`` (the objects taken as standing still, the behaviour before this module).

System III's constraint reward ``r_c`` needs no prediction of the objects: it is computed after the rollout
against the layout actually observed with each next state (``info["objects"]`` of step ``t``, i.e.
``L_{t+1}``), which the agent knows by the time it updates.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from s3formal.eval.evaluator import CompiledSpec
from s3formal.rl.constraint import stack_objects

__all__ = ["MOTION_MODES", "LayoutMotion", "extrapolate", "horizon_layouts", "pack_array", "unpack_array"]

MOTION_MODES = ("constant-velocity", "static")


def _numeric(value: Any) -> np.ndarray | None:
    """``value`` as a float array, or None when it is ragged (an object array: sets of different sizes)."""
    arr = np.asarray(value)
    return None if arr.dtype == object else arr.astype(np.float64, copy=False)


def pack_array(a: Any) -> dict[str, list[Any]]:
    """An array as plain lists with its shape (a checkpoint holds no numpy arrays; ``tolist`` alone loses the
    trailing dimensions of an empty array: an empty set of ``vec2`` objects, ``(0, 2)``, became ``[]``)."""
    arr = np.asarray(a, dtype=np.float64)
    return {"shape": list(arr.shape), "data": arr.reshape(-1).tolist()}


def unpack_array(x: Any, like: Any = None) -> np.ndarray:
    """Inverse of :func:`pack_array`. Checkpoints written before it hold plain nested lists; an empty one of
    those takes the shape of ``like`` (the live value) where it has no elements either."""
    if isinstance(x, dict) and "shape" in x:
        return np.asarray(x["data"], dtype=np.float64).reshape(x["shape"])
    arr = np.asarray(x, dtype=np.float64)
    if arr.size == 0 and like is not None and np.asarray(like).size == 0:
        return arr.reshape(np.asarray(like).shape)
    return arr


class LayoutMotion:
    """The velocities ``L_t - L_{t-1}`` of the objects in ``N`` envs' layouts (``(N, ...)`` per name)."""

    def __init__(self, mode: str = "constant-velocity") -> None:
        if mode not in MOTION_MODES:
            raise ValueError(f"unknown motion mode {mode!r}")
        self.mode = mode
        self.prev: dict[str, np.ndarray] | None = None
        self.velocity: dict[str, np.ndarray] | None = None

    def observe(self, layout: Mapping[str, Any], fresh: np.ndarray | None = None) -> None:
        """Take the layouts of a new step; ``fresh[i]``: env ``i``'s layout starts a new episode (no velocity
        from the previous one)."""
        cur = {k: a for k, v in layout.items() if (a := _numeric(v)) is not None}
        if self.mode == "static":
            self.prev, self.velocity = cur, None
            return
        velocity: dict[str, np.ndarray] = {}
        for name, now in cur.items():
            before = None if self.prev is None else self.prev.get(name)
            if before is None or before.shape != now.shape:
                continue
            v = now - before
            if fresh is not None and fresh.any():
                v[np.asarray(fresh, dtype=bool)] = 0.0
            if v.any():
                velocity[name] = v
        self.prev, self.velocity = cur, velocity or None

    def reset(self) -> None:
        self.prev = self.velocity = None

    def state_dict(self) -> dict[str, Any]:
        """Plain lists with their shapes (a checkpoint holds no numpy arrays)."""
        return {
            "prev": None if self.prev is None else {k: pack_array(v) for k, v in self.prev.items()},
            "velocity": (
                None if self.velocity is None else {k: pack_array(v) for k, v in self.velocity.items()}
            ),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        prev, vel = state.get("prev"), state.get("velocity")
        self.prev = None if prev is None else {k: unpack_array(v) for k, v in prev.items()}
        self.velocity = None if vel is None else {k: unpack_array(v) for k, v in vel.items()}


def extrapolate(
    layout: Mapping[str, Any], velocity: Mapping[str, np.ndarray] | None, steps: int
) -> dict[str, Any]:
    """``L + steps * v`` for the objects with a velocity; the others as they are."""
    if not velocity:
        return dict(layout)
    return {k: (np.asarray(v, dtype=np.float64) + steps * velocity[k]) if k in velocity else v
            for k, v in layout.items()}


def horizon_layouts(
    spec: CompiledSpec, layout: Mapping[str, Any], velocity: Mapping[str, np.ndarray] | None, horizon: int
) -> tuple[dict[str, Any], bool]:
    """The layouts of the ``horizon`` predicted steps as one batch of rows, and whether they differ per
    step: with a velocity, ``H * N`` rows, step-major (row ``h * N + i`` is env ``i``'s ``L_t + (h + 1) v``);
    without one, the ``N`` rows of ``L_t`` alone."""
    if not velocity:
        return stack_objects(spec, [layout]), False
    return stack_objects(spec, [extrapolate(layout, velocity, h + 1) for h in range(horizon)]), True
