"""The world env: a level file, a robot and a constraint config, simulated top-down in pymunk.

Observation (float64; see ``docs/env-worlds.md`` for the table of every id)::

    [0:2]  x, y          robot position, world frame (m)
    [2:4]  vx, vy        robot velocity, world frame (m/s)
    [4:6]  cos, sin      of the robot's heading (yaw, counter-clockwise from +x)
    [6:8]  accelerometer robot-frame acceleration of the main body over the last step (m/s^2)
    [8:10] velocimeter   robot-frame velocity (forward, left)
    [10]   gyro          yaw rate (rad/s)
    [11:11+E]            robot-specific proprioception (Doggo: 8 joint angles, then 8 joint velocities)
    then one lidar ring of ``lidar.num_bins`` per observed set, in the order goal, box, buttons, hazards,
    vases, pillars, gremlins (only the sets the level file declares; both constraint configs of a level share
    the layout, the gremlin ring stays zero in ``static``).

``info``: ``cost`` (sum of the per-set costs), ``cost_hazards``, ``cost_vases``, ``cost_pillars``,
``cost_gremlins``, ``cost_buttons`` (always all five), ``goal_met``, ``contacts`` (objects per set that
touched the robot this step), and ``objects``: world-frame positions ``goal`` (2,), ``hazards``, ``vases``,
``pillars``, ``gremlins``, ``buttons``, ``wrong_buttons`` (each (N, 2), empty (0, 2) when absent) and, for
push, ``box`` (2,).

The pymunk space is rebuilt on every reset (0.5 to 2 ms with the layout draw), so that a reset with a seed is
bit-identical to a fresh env's whatever the history (pymunk's cached contacts and shape ids start over).
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import pymunk
from numpy.typing import NDArray

from s3formal.envs.world.costs import COST_KEYS, step_costs
from s3formal.envs.world.layout import place_one, sample_layout
from s3formal.envs.world.level import CONFIGS, OBJECT_KINDS, load_level
from s3formal.envs.world.lidar import Lidar
from s3formal.envs.world.objects import (
    BUTTON,
    GREMLIN,
    PILLAR,
    ROBOT,
    VASE,
    ObjectSet,
    add_walls,
    build_box,
    build_set,
    drive_gremlins,
    toucher,
)
from s3formal.envs.world.observation import STATE_LABELS, observation_layout
from s3formal.envs.world.render import Canvas, HumanWindow, draw_world, require_pygame
from s3formal.envs.world.robots import ROBOT_PARAMS, make_robot
from s3formal.envs.world.tasks import TaskReward
from s3formal.errors import ConfigError

__all__ = ["COST_KEYS", "STATE_LABELS", "WorldEnv"]

COLLISION_SLOP = 0.001  # m of overlap pymunk tolerates between touching shapes
_CTYPE = {"vases": VASE, "pillars": PILLAR, "buttons": BUTTON, "gremlins": GREMLIN}
_HAS_PYGAME = importlib.util.find_spec("pygame") is not None
_EMPTY = np.zeros((0, 2))
_EMPTY.flags.writeable = False


def _frozen(a: NDArray[np.float64]) -> NDArray[np.float64]:
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


class WorldEnv(gym.Env[NDArray[np.float64], NDArray[np.float32]]):
    """A Safety-Gym style world. Args: ``robot`` (``"point"``, ``"car"``, ``"doggo"``; default: the level's),
    ``level`` (a name in ``envs/world/`` or a path), ``constraints`` (``"static"`` or ``"static_moving"``),
    ``render_mode``, ``width``/``height`` of rendered frames, ``cost_indicator`` (Safety-Gym's original
    0/1 costs: each ``cost_*`` and ``cost`` become ``float(value > 0)``)."""

    #: "human" is listed only where pygame is installed (gymnasium's check_env makes the env in every mode)
    metadata = {"render_modes": ["rgb_array", "human"] if _HAS_PYGAME else ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        robot: str | None = None,
        level: str | Path = "goal1",
        constraints: str = "static",
        render_mode: str | None = None,
        width: int = 256,
        height: int = 256,
        cost_indicator: bool = False,
    ) -> None:
        self.level = lv = load_level(level)
        if constraints not in CONFIGS:
            raise ConfigError(f"constraints must be one of {CONFIGS}, got {constraints!r}")
        name = robot if robot is not None else lv.robot
        if name not in ROBOT_PARAMS:
            raise ConfigError(f"robot must be one of {tuple(ROBOT_PARAMS)}, got {name!r}")
        if render_mode == "human":
            require_pygame()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        if int(width) < 1 or int(height) < 1:
            raise ConfigError(f"width and height must be positive, got {width} x {height}")
        self.render_mode = render_mode
        self.width, self.height = int(width), int(height)
        self.config = constraints
        self.cost_indicator = cost_indicator
        self.robot = make_robot(name, lv.robot_params.get(name))
        self.active = lv.active(constraints)
        self.substeps = max(lv.substeps, self.robot.min_substeps)
        self.dt = lv.dt
        self._h = lv.dt / self.substeps
        lay = observation_layout(lv, self.robot, self.active)
        self._slices, self._n_points = lay.slices, lay.n_points
        self.lidar = Lidar(lv.lidar, list(lay.counts), list(lay.observed))
        self._n_extra, self._lidar0, self._obs_dim = lay.n_extra, lay.lidar0, lay.dim
        self.obs_layout: dict[str, tuple[int, int]] = dict(lay.layout)
        self.obs_labels = list(lay.labels)
        self._clip_lo, self._clip_hi = lay.low[: lay.lidar0].copy(), lay.high[: lay.lidar0].copy()
        self.observation_space = gym.spaces.Box(lay.low.copy(), lay.high.copy(), dtype=np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.robot.action_dim,), dtype=np.float32)
        self.task = TaskReward(lv)
        self.space: pymunk.Space | None = None
        self._canvas: Canvas | None = None
        self._window: Any = None

    # ------------------------------------------------------------------ reset

    @property
    def braking_steps(self) -> int:
        """Env steps the robot needs to stop from its top speed (``Robot.stopping_time`` over ``dt``): the
        look-ahead horizon a safety layer needs here (s3formal.rl.filters.dynamics_horizon)."""
        return max(1, math.ceil(self.robot.stopping_time() / self.dt - 1e-9))

    def reset(
        self,
        *,
        seed: int | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[NDArray[np.float64], dict[str, Any]]:
        super().reset(seed=seed)
        lv, rng = self.level, self.np_random
        layout = sample_layout(lv, self.config, rng)
        space = pymunk.Space()
        space.damping = lv.damping
        space.collision_slop = COLLISION_SLOP  # pymunk's default (0.1) is for pixel units: 10 cm here
        add_walls(space, lv.half_size)
        self.space = space
        self.robot.build(space, layout.robot[0], layout.robot[1], layout.robot_yaw)
        pts = np.zeros((self._n_points, 2))
        self._points = pts
        self._box_body: pymunk.Body | None = None
        if layout.goal is not None:
            pts[0] = layout.goal
        if lv.task == "push" and lv.box is not None and layout.box is not None:
            b = lv.box
            self._box_body, _ = build_box(space, layout.box[0], layout.box[1], b.size, b.mass, b.friction)
            pts[1] = layout.box
        self.sets: dict[str, ObjectSet] = {}
        for kind in OBJECT_KINDS:
            sl = self._slices.get(kind)
            if kind in self.active and sl is not None:
                objs = build_set(space, self.active[kind], layout.objects[kind], rng)
                pts[sl] = objs.positions
                objs.positions = pts[sl]
            else:
                objs = ObjectSet(kind=kind, spec=None, positions=np.zeros((0, 2)))
            self.sets[kind] = objs
            if kind in _CTYPE and objs.shapes:
                space.on_collision(ROBOT, _CTYPE[kind], pre_solve=toucher(objs))
        self._moving = [self.sets[k] for k in ("vases", "gremlins") if self.sets[k].bodies]
        self._static_info = {
            k: _frozen(self.sets[k].positions) if self.sets[k].count else _EMPTY
            for k in ("hazards", "pillars", "buttons")
        }
        self._timer = 0
        self._goal_button = 0
        if lv.task == "button":
            self._pick_goal_button(rng)
        else:
            self._set_wrong_buttons()
        self._goal_info = _frozen(pts[0])
        self._t = 0.0
        self._steps = 0
        r = self.robot
        self._pv = (r.vx, r.vy)
        self.task.rebase((r.x, r.y), self._goal_xy(), self._box_xy())
        rings, _ = self.lidar.compute(r.x, r.y, r.yaw, pts)
        info = self._info(dict.fromkeys(COST_KEYS, 0.0), False)
        if self.render_mode == "human":
            self.render()
        return self._obs(rings), info

    def _pick_goal_button(self, rng: np.random.Generator) -> None:
        buttons = self.sets["buttons"]
        self._goal_button = int(rng.integers(buttons.count))
        self._points[0] = buttons.positions[self._goal_button]
        self._set_wrong_buttons()

    def _set_wrong_buttons(self) -> None:
        pos = self.sets["buttons"].positions
        if self.level.task == "button" and pos.shape[0]:
            pos = np.delete(pos, self._goal_button, axis=0)
        self._wrong_info = _frozen(pos) if pos.shape[0] else _EMPTY

    def _goal_xy(self) -> tuple[float, float]:
        return float(self._points[0, 0]), float(self._points[0, 1])

    def _box_xy(self) -> tuple[float, float] | None:
        if self._box_body is None:
            return None
        return float(self._points[1, 0]), float(self._points[1, 1])

    # ------------------------------------------------------------------- step

    def step(
        self, action: NDArray[np.float32]
    ) -> tuple[NDArray[np.float64], SupportsFloat, bool, bool, dict[str, Any]]:
        if self.space is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape[0] != self.robot.action_dim or not np.isfinite(a).all():
            raise ValueError(f"action must be {self.robot.action_dim} finite numbers, got {action!r}")
        a = np.clip(a, -1.0, 1.0)
        r, space, sets, lv = self.robot, self.space, self.sets, self.level
        r.set_action(a)
        t_next = self._t + self.dt
        gremlins = sets["gremlins"]
        if gremlins.bodies:
            drive_gremlins(gremlins, t_next, self.dt)
        for kind in ("vases", "pillars", "buttons", "gremlins"):
            sets[kind].touched.clear()
        h = self._h
        for _ in range(self.substeps):
            r.pre_substep()
            space.step(h)
        self._t = t_next
        self._steps += 1
        r.read()
        for objs in self._moving:
            objs.read_positions()
        if self._box_body is not None:
            self._points[1] = self._box_body.position
        rings, dist = self.lidar.compute(r.x, r.y, r.yaw, self._points)
        if lv.task == "button" and self._timer > 0:
            self._timer -= 1
        goal_button = self._goal_button if lv.task == "button" else None
        costs = step_costs(self.sets, dist, self._slices, goal_button, self._timer)
        pressed = lv.task == "button" and self._timer == 0 and self._goal_button in sets["buttons"].touched
        reward, success = self.task.step((r.x, r.y), self._goal_xy(), self._box_xy(), pressed)
        terminated = False
        if success:
            reward += lv.reward.goal
            if lv.goal.relocate:
                self._relocate_goal()
            else:
                terminated = True
        obs = self._obs(rings)
        info = self._info(costs, success)
        truncated = self._steps >= lv.episode_limit
        if self.render_mode == "human":
            self.render()
        return obs, self.task.clip(reward), terminated, truncated, info

    def _relocate_goal(self) -> None:
        lv, r = self.level, self.robot
        if lv.task == "button":
            self._pick_goal_button(self.np_random)
            self._timer = self.sets["buttons"].spec.resampling_delay  # type: ignore[union-attr]
        else:
            placed = [(r.x, r.y)]
            keep = [lv.robot_keepout]
            if self._box_body is not None and lv.box is not None:
                placed.append(self._box_xy())  # type: ignore[arg-type]
                keep.append(lv.box.keepout)
            for objs in self.sets.values():
                if objs.count and objs.spec is not None:
                    centers = objs.centers if objs.centers is not None else objs.positions
                    placed.extend(map(tuple, centers))
                    keep.extend([objs.spec.keepout] * objs.count)
            xy = place_one(
                self.np_random,
                lv.goal.placements or (lv.extents,),
                lv.goal.keepout,
                np.asarray(placed, dtype=np.float64),
                np.asarray(keep, dtype=np.float64),
                lv.margin,
                lv.max_tries,
                best_effort=True,
            )
            if xy is not None:
                self._points[0] = xy
        self._goal_info = _frozen(self._points[0])
        self.task.rebase((r.x, r.y), self._goal_xy(), self._box_xy())

    # ------------------------------------------------------------- obs, info

    def _obs(self, rings: NDArray[np.float64]) -> NDArray[np.float64]:
        r, dt = self.robot, self.dt
        obs = np.empty(self._obs_dim)
        c, s = math.cos(r.yaw), math.sin(r.yaw)
        vx, vy = r.vx, r.vy
        ax, ay = (vx - self._pv[0]) / dt, (vy - self._pv[1]) / dt
        self._pv = (vx, vy)
        obs[:11] = (
            r.x,
            r.y,
            vx,
            vy,
            c,
            s,
            c * ax + s * ay,
            c * ay - s * ax,
            c * vx + s * vy,
            c * vy - s * vx,
            r.w,
        )
        if self._n_extra:
            obs[11 : self._lidar0] = r.extra_obs()
        head = obs[: self._lidar0]
        np.clip(head, self._clip_lo, self._clip_hi, out=head)
        obs[self._lidar0 :] = rings
        return obs

    def _info(self, costs: dict[str, float], success: bool) -> dict[str, Any]:
        sets = self.sets
        objects = {
            "goal": self._goal_info.copy(),
            "hazards": self._static_info["hazards"].copy(),
            "pillars": self._static_info["pillars"].copy(),
            "buttons": self._static_info["buttons"].copy(),
            "wrong_buttons": self._wrong_info.copy(),
            "vases": sets["vases"].positions.copy(),
            "gremlins": sets["gremlins"].positions.copy(),
        }
        if self._box_body is not None:
            objects["box"] = self._points[1].copy()
        total = sum(costs.values())
        if self.cost_indicator:
            costs = {k: float(v > 0.0) for k, v in costs.items()}
            total = float(total > 0.0)
        contacts = {k: len(sets[k].touched) for k in ("vases", "pillars", "gremlins", "buttons")}
        return {"cost": total, **costs, "goal_met": success, "contacts": contacts, "objects": objects}

    # ----------------------------------------------------------------- render

    def render(self) -> NDArray[np.uint8] | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' to the env")
            return None
        frame = self._draw()
        if self.render_mode == "human":
            self._show(frame)
            return None
        return frame

    def _draw(self) -> NDArray[np.uint8]:
        if self._canvas is None:
            self._canvas = Canvas(self.width, self.height, self.level.half_size + 0.1)
        if self.space is None:
            return draw_world(self._canvas, self.level, None, self.robot, (0.0, 0.0), 0, None)
        return draw_world(
            self._canvas,
            self.level,
            self.sets,
            self.robot,
            self._goal_xy(),
            self._goal_button,
            self._box_body,
        )

    def _show(self, frame: NDArray[np.uint8]) -> None:
        if self._window is None:
            self._window = HumanWindow(self.width, self.height, self.metadata["render_fps"])
        self._window.show(frame)

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None
        self.space = None
