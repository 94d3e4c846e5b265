"""The legged robot: a torso with four two-segment legs on motorised joints (a stand-in for Doggo)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pymunk
from numpy.typing import NDArray

from s3formal.envs.world.objects import ROBOT, ROBOT_FILTER, SURFACE_FRICTION
from s3formal.envs.world.robot import ROBOT_COLOR, Robot

if TYPE_CHECKING:
    from s3formal.envs.world.render import Canvas

__all__ = ["DoggoParams", "DoggoRobot"]


@dataclass(frozen=True)
class DoggoParams:
    """A four-legged stand-in for Doggo: torso, and per leg a thigh and a shin on motorised joints."""

    torso_length: float = 0.24
    torso_width: float = 0.12
    torso_mass: float = 1.0
    thigh_length: float = 0.1
    shin_length: float = 0.1
    leg_mass: float = 0.1
    leg_radius: float = 0.02
    hip_range: float = 0.8  # rad either side of the rest pose
    knee_range: float = 1.2
    hip_rate: float = 8.0  # rad/s at action = 1 (velocity-servo motors)
    knee_rate: float = 8.0
    hip_torque: float = 2.0  # N m motor limit
    knee_torque: float = 1.0
    foot_grip: float = 10.0  # N: friction limit of a planted foot (knee straight)
    foot_slip: float = 0.3  # N: friction limit of a lifted foot (knee bent past lift_angle)
    plant_angle: float = 0.3  # |knee| below this: fully planted
    lift_angle: float = 0.6  # |knee| above this: fully lifted
    torso_drag: float = 0.5  # N: belly friction of the torso
    substeps: float = 4  # minimum pymunk substeps per env step


# leg order: front-left, front-right, rear-left, rear-right; (x sign, y sign) of each hip
_LEGS = (("fl", 1.0, 1.0), ("fr", 1.0, -1.0), ("rl", -1.0, 1.0), ("rr", -1.0, -1.0))
_HIP_REST = tuple(sy * math.pi / 2 for _, _, sy in _LEGS)  # thigh angle relative to the torso at rest


class DoggoRobot(Robot):
    """A torso with four two-segment legs sprawled sideways (top view of a lizard-like quadruped).

    Eight joints (hip and knee per leg, in the order ``fl, fr, rl, rr``): each is a pivot with a rotary limit
    and a :class:`pymunk.SimpleMotor`; ``action[i]`` sets the motor's rate to ``action[i] * hip_rate`` (or
    ``knee_rate``) under a torque limit, so zero action holds the pose. Ground contact: each foot (the shin's
    tip) has a Coulomb friction joint to the ground whose force limit depends on the knee: a straight knee
    plants the foot (``foot_grip``), a bent knee lifts it (``foot_slip``). Walking therefore needs a gait:
    sweep planted legs backwards and lifted legs forwards. A hip angle is positive counter-clockwise, so a
    positive hip angle moves a left foot backwards and a right foot forwards.
    """

    name = "doggo"
    action_dim = 8

    def __init__(self, params: DoggoParams) -> None:
        super().__init__()
        self.p = params
        # a straight leg pointing away from the centre reaches farthest
        hip = math.hypot(params.torso_length / 2 - 0.02, params.torso_width / 2)
        legs = params.thigh_length + params.shin_length + params.leg_radius
        self.bounding_radius = max(hip + legs, math.hypot(params.torso_length, params.torso_width) / 2)
        self.min_substeps = max(1, int(params.substeps))
        self._rates = np.array([params.hip_rate, params.knee_rate] * 4)
        self.parts: list[pymunk.Body] = []
        self.motors: list[pymunk.SimpleMotor] = []
        self.feet: list[pymunk.PivotJoint] = []
        self.q = [0.0] * 8
        self.dq = [0.0] * 8
        self.grip = [1.0] * 4

    def _segment(
        self,
        space: pymunk.Space,
        ax: float,
        ay: float,
        ux: float,
        uy: float,
        length: float,
    ) -> pymunk.Body:
        p = self.p
        half = length / 2
        a, b = (-half, 0.0), (half, 0.0)
        body = pymunk.Body(p.leg_mass, pymunk.moment_for_segment(p.leg_mass, a, b, p.leg_radius))
        body.position = (ax + ux * half, ay + uy * half)
        body.angle = math.atan2(uy, ux)
        shape = pymunk.Segment(body, a, b, p.leg_radius)
        shape.friction = SURFACE_FRICTION
        shape.collision_type = ROBOT
        shape.filter = ROBOT_FILTER
        space.add(body, shape)
        self.shapes.append(shape)
        self.parts.append(body)
        return body

    def _joint(
        self,
        space: pymunk.Space,
        a: pymunk.Body,
        b: pymunk.Body,
        at: tuple[float, float],
        limit: float,
        torque: float,
    ) -> None:
        rest = b.angle - a.angle  # the joint angle is measured from the build pose
        pivot = pymunk.PivotJoint(a, b, at)
        lim = pymunk.RotaryLimitJoint(a, b, rest - limit, rest + limit)
        motor = pymunk.SimpleMotor(a, b, 0.0)
        motor.max_force = torque
        for c in (pivot, lim, motor):
            c.collide_bodies = False
        space.add(pivot, lim, motor)
        self.motors.append(motor)

    def build(self, space: pymunk.Space, x: float, y: float, yaw: float) -> None:
        p = self.p
        torso = pymunk.Body(
            p.torso_mass, pymunk.moment_for_box(p.torso_mass, (p.torso_length, p.torso_width))
        )
        torso.position = (x, y)
        torso.angle = yaw
        shape = pymunk.Poly.create_box(torso, (p.torso_length, p.torso_width))
        shape.friction = SURFACE_FRICTION
        shape.collision_type = ROBOT
        shape.filter = ROBOT_FILTER
        space.add(torso, shape)
        self.body, self.shapes, self.parts = torso, [shape], [torso]
        self.motors, self.feet = [], []
        self.grip = [1.0] * 4
        c, s = math.cos(yaw), math.sin(yaw)
        for _, sx, sy in _LEGS:
            hx, hy = sx * (p.torso_length / 2 - 0.02), sy * p.torso_width / 2
            hip = (x + c * hx - s * hy, y + s * hx + c * hy)
            ux, uy = -s * sy, c * sy  # sideways, away from the torso
            thigh = self._segment(space, hip[0], hip[1], ux, uy, p.thigh_length)
            self._joint(space, torso, thigh, hip, p.hip_range, p.hip_torque)
            knee = (hip[0] + ux * p.thigh_length, hip[1] + uy * p.thigh_length)
            shin = self._segment(space, knee[0], knee[1], ux, uy, p.shin_length)
            self._joint(space, thigh, shin, knee, p.knee_range, p.knee_torque)
            foot = pymunk.PivotJoint(space.static_body, shin, (0.0, 0.0), (p.shin_length / 2, 0.0))
            foot.max_bias = 0.0
            foot.max_force = p.foot_grip
            space.add(foot)
            self.feet.append(foot)
        belly = pymunk.PivotJoint(space.static_body, torso, (0.0, 0.0), (0.0, 0.0))
        belly.max_bias = 0.0
        belly.max_force = p.torso_drag
        turn = pymunk.GearJoint(space.static_body, torso, 0.0, 1.0)
        turn.max_bias = 0.0
        turn.max_force = p.torso_drag * p.torso_length
        space.add(belly, turn)
        self.read()

    def stopping_time(self) -> float:
        """Zero action holds the pose, so the four planted feet brake the whole robot (torso and eight leg
        segments) at their friction limit plus the belly drag; its top speed is bounded by a foot's sweep,
        ``hip_rate * (thigh + shin)``. Time: momentum over braking force."""
        p = self.p
        mass = p.torso_mass + 8 * p.leg_mass
        top = p.hip_rate * (p.thigh_length + p.shin_length)
        return mass * top / (4 * p.foot_grip + p.torso_drag)

    def set_action(self, action: NDArray[np.float64]) -> None:
        # chipmunk's SimpleMotor drives b.w - a.w towards -rate, hence the minus sign
        rates = (np.asarray(action, dtype=np.float64) * self._rates).tolist()
        for motor, rate in zip(self.motors, rates, strict=True):
            motor.rate = -rate

    def read(self) -> None:
        super().read()
        angles = [b.angle for b in self.parts]
        omegas = [b.angular_velocity for b in self.parts]
        # parts: torso, then thigh and shin per leg; a hip joins torso and thigh, a knee thigh and shin
        p = self.p
        span = p.lift_angle - p.plant_angle
        for leg in range(4):
            t, sh = 1 + 2 * leg, 2 + 2 * leg
            self.q[2 * leg] = angles[t] - angles[0] - _HIP_REST[leg]
            self.q[2 * leg + 1] = angles[sh] - angles[t]
            self.dq[2 * leg] = omegas[t] - omegas[0]
            self.dq[2 * leg + 1] = omegas[sh] - omegas[t]
            grip = min(1.0, max(0.0, (p.lift_angle - abs(self.q[2 * leg + 1])) / span)) if span > 0 else 1.0
            if grip != self.grip[leg]:
                self.grip[leg] = grip
                if self.feet:
                    self.feet[leg].max_force = p.foot_slip + grip * (p.foot_grip - p.foot_slip)

    def extra_labels(self) -> list[str]:
        names = [f"{j}_{leg}" for leg, _, _ in _LEGS for j in ("hip", "knee")]
        return [f"q_{n}" for n in names] + [f"dq_{n}" for n in names]

    def extra_obs(self) -> list[float]:
        return self.q + self.dq

    def draw(self, canvas: Canvas) -> None:
        p = self.p
        for i, body in enumerate(self.parts[1:]):
            x, y = body.position
            c, s = math.cos(body.angle), math.sin(body.angle)
            half = (p.thigh_length if i % 2 == 0 else p.shin_length) / 2
            r = p.leg_radius
            pts = [
                (x + c * dx - s * dy, y + s * dx + c * dy)
                for dx, dy in ((half, r), (-half, r), (-half, -r), (half, -r))
            ]
            canvas.polygon(pts, (150, 30, 30))
            if i % 2 == 1:
                g = self.grip[i // 2]
                canvas.circle(x + c * half, y + s * half, r * 1.6, (int(60 + 160 * g), 60, 60))
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        hl, hw = p.torso_length / 2, p.torso_width / 2
        pts = [
            (self.x + c * dx - s * dy, self.y + s * dx + c * dy)
            for dx, dy in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))
        ]
        canvas.polygon(pts, ROBOT_COLOR)
        canvas.circle(self.x + c * hl * 0.7, self.y + s * hl * 0.7, hw * 0.4, (255, 230, 230))
