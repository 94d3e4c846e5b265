"""The robot base class: a main body in a pymunk space, its structured state and proprioception hooks."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import TYPE_CHECKING, ClassVar

import numpy as np
import pymunk
from numpy.typing import NDArray

from s3formal.envs.world.objects import ROBOT, ROBOT_FILTER, SURFACE_FRICTION

if TYPE_CHECKING:
    from s3formal.envs.world.render import Canvas

__all__ = ["ROBOT_COLOR", "Robot"]

ROBOT_COLOR = (200, 40, 40)


class Robot(ABC):
    """A robot in a pymunk space. ``read()`` refreshes the main body's state after a step."""

    name: ClassVar[str]
    action_dim: ClassVar[int]
    #: radius of a disc around the main body's position that contains the whole robot in every pose
    bounding_radius: float
    min_substeps: int = 1

    def __init__(self) -> None:
        self.body: pymunk.Body
        self.shapes: list[pymunk.Shape] = []
        self.x = self.y = self.vx = self.vy = self.yaw = self.w = 0.0

    def stopping_time(self) -> float:
        """Seconds the main body needs to stop from its top speed under full braking (the safety layer's
        look-ahead horizon is this many seconds of predictions: ``WorldEnv.braking_steps``)."""
        return 0.0

    @abstractmethod
    def build(self, space: pymunk.Space, x: float, y: float, yaw: float) -> None:
        """Create the robot's bodies, shapes and joints in ``space``."""

    @abstractmethod
    def set_action(self, action: NDArray[np.float64]) -> None:
        """Take a clipped action in ``[-1, 1]^action_dim`` (held for the whole env step)."""

    def _add_body(
        self,
        space: pymunk.Space,
        mass: float,
        moment: float,
        make_shape: Callable[[pymunk.Body], pymunk.Shape],
        pose: tuple[float, float, float],
    ) -> None:
        """One rigid body with one robot-collision shape, at ``pose`` (x, y, yaw), added to ``space``."""
        body = pymunk.Body(mass, moment)
        body.position = (pose[0], pose[1])
        body.angle = pose[2]
        shape = make_shape(body)
        shape.friction = SURFACE_FRICTION
        shape.collision_type = ROBOT
        shape.filter = ROBOT_FILTER
        space.add(body, shape)
        self.body, self.shapes = body, [shape]
        self.read()

    def pre_substep(self) -> None:  # noqa: B027 - optional hook, a no-op for motor-driven robots
        """Apply this substep's forces (pymunk clears forces after every step)."""

    def read(self) -> None:
        b = self.body
        self.x, self.y = b.position
        self.vx, self.vy = b.velocity
        self.yaw = b.angle
        self.w = b.angular_velocity

    def extra_labels(self) -> list[str]:
        """Names of the robot-specific proprioception entries (after the generic ones)."""
        return []

    def extra_obs(self) -> list[float]:
        return []

    @abstractmethod
    def draw(self, canvas: Canvas) -> None:
        """Paint the robot onto a render canvas (world coordinates)."""
