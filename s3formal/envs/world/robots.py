"""The three robots, top-down on pymunk (no gravity; ground contact is emulated, see each class).

All robots share the structured state the env exposes (position, velocity, heading of the main body) and the
generic proprioception (accelerometer, velocimeter, gyro of the main body, in the robot frame); a robot may
add its own (the legged robot adds joint angles and joint velocities). Physical parameters are dataclasses
whose fields a level file may override in ``[robot.point]``, ``[robot.car]`` or ``[robot.doggo]``. The base
class is in :mod:`s3formal.envs.world.robot`, the legged robot in :mod:`s3formal.envs.world.doggo`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
import pymunk
from numpy.typing import NDArray

from s3formal.envs.world.doggo import DoggoParams, DoggoRobot
from s3formal.envs.world.robot import ROBOT_COLOR, Robot

if TYPE_CHECKING:
    from s3formal.envs.world.render import Canvas

__all__ = [
    "ROBOT_PARAMS",
    "CarParams",
    "CarRobot",
    "DoggoParams",
    "DoggoRobot",
    "PointParams",
    "PointRobot",
    "Robot",
    "make_robot",
]


@dataclass(frozen=True)
class PointParams:
    """Safety-Gym's Point: a disc pushed along its heading and turned by a torque."""

    radius: float = 0.1
    mass: float = 1.0
    force: float = 5.0  # N at action[0] = 1 (forward)
    torque: float = 0.2  # N m at action[1] = 1 (counter-clockwise)
    linear_damping: float = 5.0  # 1/s: viscous ground drag, top speed = force / (mass * damping) = 1 m/s
    angular_damping: float = 10.0  # 1/s: top turn rate = torque / (moment * damping) = 4 rad/s


@dataclass(frozen=True)
class CarParams:
    """Differential drive: a box with a wheel force on each side and no side slip."""

    length: float = 0.24
    width: float = 0.18
    mass: float = 1.0
    wheel_force: float = 2.5  # N per wheel at action = 1 (action[0] left, action[1] right)
    wheel_offset: float = 0.09  # m from the centre line to each wheel
    linear_damping: float = 5.0  # 1/s rolling drag: top speed 2 * wheel_force / (mass * damping) = 1 m/s
    angular_damping: float = 10.0  # 1/s
    lateral_grip: float = 1.0  # fraction of the side-slip velocity the wheels remove per substep


ROBOT_PARAMS: dict[str, type] = {"point": PointParams, "car": CarParams, "doggo": DoggoParams}


class PointRobot(Robot):
    """A disc: ``action[0]`` pushes along the heading, ``action[1]`` turns it; viscous drag on both."""

    name = "point"
    action_dim = 2

    def __init__(self, params: PointParams) -> None:
        super().__init__()
        self.p = params
        self.bounding_radius = params.radius
        self._f = self._tau = 0.0

    def build(self, space: pymunk.Space, x: float, y: float, yaw: float) -> None:
        p = self.p
        moment = pymunk.moment_for_circle(p.mass, 0.0, p.radius)
        self._add_body(space, p.mass, moment, lambda b: pymunk.Circle(b, p.radius), (x, y, yaw))
        self._kd = p.linear_damping * p.mass
        self._ka = p.angular_damping * moment

    def stopping_time(self) -> float:
        """Full reverse thrust ``a = force / mass`` against the drag ``k v``: ``dv/dt = -a - k v`` stops the
        top speed ``a / k`` after ``ln(2) / k`` seconds."""
        return math.log(2.0) / self.p.linear_damping

    def set_action(self, action: NDArray[np.float64]) -> None:
        self._f = float(action[0]) * self.p.force
        self._tau = float(action[1]) * self.p.torque

    def pre_substep(self) -> None:
        b = self.body
        vx, vy = b.velocity
        a = b.angle
        f = self._f
        b.force = (f * math.cos(a) - self._kd * vx, f * math.sin(a) - self._kd * vy)
        b.torque = self._tau - self._ka * b.angular_velocity

    def draw(self, canvas: Canvas) -> None:
        r = self.p.radius
        canvas.circle(self.x, self.y, r, ROBOT_COLOR)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        tip = (self.x + c * r, self.y + s * r)
        base = [
            (self.x + c * r * 0.2 - s * r * 0.45, self.y + s * r * 0.2 + c * r * 0.45),
            (self.x + c * r * 0.2 + s * r * 0.45, self.y + s * r * 0.2 - c * r * 0.45),
        ]
        canvas.polygon([tip, *base], (255, 230, 230))


class CarRobot(Robot):
    """Differential drive: forward forces at the two wheels (``action[0]`` left, ``action[1]`` right).

    The wheels do not slip sideways (``lateral_grip`` of the side-slip velocity is removed each substep);
    the two wheel forces are applied as their resultant force along the heading and torque
    ``wheel_offset * (right - left)``, which is exactly what forces at ``(0, +-wheel_offset)`` would do.
    """

    name = "car"
    action_dim = 2

    def __init__(self, params: CarParams) -> None:
        super().__init__()
        self.p = params
        self.bounding_radius = 0.5 * math.hypot(params.length, params.width)
        self._fl = self._fr = 0.0

    def build(self, space: pymunk.Space, x: float, y: float, yaw: float) -> None:
        p = self.p
        moment = pymunk.moment_for_box(p.mass, (p.length, p.width))
        self._add_body(
            space, p.mass, moment, lambda b: pymunk.Poly.create_box(b, (p.length, p.width)), (x, y, yaw)
        )
        self._kd = p.linear_damping * p.mass
        self._ka = p.angular_damping * moment

    def stopping_time(self) -> float:
        """Both wheels in full reverse, ``2 wheel_force / mass``, against the drag ``k v``: as the Point,
        ``ln(2) / k`` seconds from the top speed."""
        return math.log(2.0) / self.p.linear_damping

    def set_action(self, action: NDArray[np.float64]) -> None:
        self._fl = float(action[0]) * self.p.wheel_force
        self._fr = float(action[1]) * self.p.wheel_force

    def pre_substep(self) -> None:
        b = self.body
        vx, vy = b.velocity
        a = b.angle
        c, s = math.cos(a), math.sin(a)
        grip = self.p.lateral_grip
        if grip > 0.0:
            lat = grip * (c * vy - s * vx)
            vx, vy = vx + lat * s, vy - lat * c
            b.velocity = (vx, vy)
        f = self._fl + self._fr
        b.force = (f * c - self._kd * vx, f * s - self._kd * vy)
        b.torque = self.p.wheel_offset * (self._fr - self._fl) - self._ka * b.angular_velocity

    def draw(self, canvas: Canvas) -> None:
        p = self.p
        c, s = math.cos(self.yaw), math.sin(self.yaw)

        def rect(cx: float, cy: float, hl: float, hw: float) -> list[tuple[float, float]]:
            wx, wy = self.x + c * cx - s * cy, self.y + s * cx + c * cy
            return [
                (wx + c * dx - s * dy, wy + s * dx + c * dy)
                for dx, dy in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))
            ]

        canvas.polygon(rect(0.0, 0.0, p.length / 2, p.width / 2), ROBOT_COLOR)
        for side in (1.0, -1.0):
            canvas.polygon(rect(0.0, side * p.wheel_offset, p.length * 0.22, 0.02), (40, 40, 40))
        canvas.polygon(rect(p.length * 0.38, 0.0, p.length * 0.08, p.width * 0.3), (255, 230, 230))


def make_robot(name: str, overrides: dict[str, Any] | None = None) -> Robot:
    """Build a robot from its name and (checked) parameter overrides."""
    cls = ROBOT_PARAMS[name]
    params = replace(cls(), **(overrides or {}))
    if name == "point":
        return PointRobot(params)
    if name == "car":
        return CarRobot(params)
    return DoggoRobot(params)
