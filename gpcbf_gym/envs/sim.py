"""A thin PyBullet simulator: one physics client, a fixed time step, visual markers, a camera.

Each instance owns its own physics client (``BulletClient``), so several environments can live
in one process. Gravity is set explicitly: PyBullet's default is zero.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.envs._quiet import stdout_to_stderr
from gpcbf_gym.robot._validate import positive
from gpcbf_gym.robot.model import GRAVITY

with stdout_to_stderr():  # PyBullet's import banner goes to stderr, not the user's stdout
    import pybullet as p
    from pybullet_utils.bullet_client import BulletClient


class PyBulletSim:
    """PyBullet physics client stepped at ``physics_dt``.

    Args:
        physics_dt: physics time step, s (> 0).
        gui: open PyBullet's GUI instead of the headless DIRECT server.
    """

    def __init__(self, physics_dt: float, gui: bool = False) -> None:
        self.physics_dt = positive("physics_dt", physics_dt)
        self.steps = 0
        """Physics steps taken (a key for caches of the simulated state)."""
        with stdout_to_stderr():  # "argv[0]=" at every connection
            self.client = BulletClient(connection_mode=p.GUI if gui else p.DIRECT)
        self.client.setPhysicsEngineParameter(fixedTimeStep=self.physics_dt, numSubSteps=0)
        self.client.setGravity(*GRAVITY)
        if gui:
            self.client.configureDebugVisualizer(p.COV_ENABLE_GUI, 0)

    def step(self) -> None:
        """Advance the physics by one ``physics_dt``."""
        self.client.stepSimulation()
        self.steps += 1

    def add_marker(self, radius: float, rgba: tuple[float, float, float, float]) -> int:
        """Create a visual-only sphere (no collision shape, no mass); return its body id."""
        shape = self.client.createVisualShape(p.GEOM_SPHERE, radius=radius, rgbaColor=rgba)
        return int(self.client.createMultiBody(baseMass=0.0, baseVisualShapeIndex=shape))

    def add_shape(self, shape: Any, rgba: tuple[float, float, float, float]) -> int:
        """Create a static body for a plane, box or capsule (:mod:`gpcbf_gym.shapes`; a plane
        drawn as a 3 m square slab 1 cm thick behind it), with a visual and a collision shape
        that collides with nothing (the arm passes through, so a violation is measured, as for
        the spheres' markers); return its body id."""
        from gpcbf_gym.shapes import Box, Capsule, Plane

        client = self.client
        if isinstance(shape, Plane):
            normal = np.array(shape.normal)
            half = [1.5, 1.5, 0.005]
            position = np.array(shape.point) - 0.005 * normal
            orientation = _z_to(normal)
            visual = client.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba)
            collision = client.createCollisionShape(p.GEOM_BOX, halfExtents=half)
        elif isinstance(shape, Box):
            half = [h + shape.radius for h in shape.half_extents]
            position = np.array(shape.center)
            orientation = list(client.getQuaternionFromEuler(shape.rpy))
            visual = client.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba)
            collision = client.createCollisionShape(p.GEOM_BOX, halfExtents=half)
        elif isinstance(shape, Capsule):
            a, b = np.array(shape.a), np.array(shape.b)
            length = float(np.linalg.norm(b - a))
            position = 0.5 * (a + b)
            orientation = _z_to((b - a) / length)
            visual = client.createVisualShape(
                p.GEOM_CAPSULE, radius=shape.radius, length=length, rgbaColor=rgba
            )
            collision = client.createCollisionShape(
                p.GEOM_CAPSULE, radius=shape.radius, height=length
            )
        else:
            raise TypeError(f"add_shape draws planes, boxes and capsules, got {shape!r}")
        body = int(
            client.createMultiBody(
                baseMass=0.0,
                baseCollisionShapeIndex=collision,
                baseVisualShapeIndex=visual,
                basePosition=np.asarray(position).tolist(),
                baseOrientation=orientation,
            )
        )
        client.setCollisionFilterGroupMask(body, -1, 0, 0)
        return body

    def move_marker(self, body: int, position: ArrayLike) -> None:
        """Place a marker body at ``position`` (3,) m."""
        self.client.resetBasePositionAndOrientation(
            body, np.asarray(position).tolist(), [0.0, 0.0, 0.0, 1.0]
        )

    def render(
        self,
        width: int = 480,
        height: int = 360,
        target: tuple[float, float, float] = (0.15, 0.05, 0.25),
        distance: float = 0.9,
        yaw: float = 50.0,
        pitch: float = -25.0,
    ) -> NDArray[np.uint8]:
        """Headless camera image (TinyRenderer), shape ``(height, width, 3)``, uint8."""
        view = self.client.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=target,
            distance=distance,
            yaw=yaw,
            pitch=pitch,
            roll=0.0,
            upAxisIndex=2,
        )
        projection = self.client.computeProjectionMatrixFOV(
            fov=60.0, aspect=width / height, nearVal=0.05, farVal=5.0
        )
        image: Any = self.client.getCameraImage(
            width,
            height,
            viewMatrix=view,
            projectionMatrix=projection,
            renderer=p.ER_TINY_RENDERER,
        )
        rgba = np.asarray(image[2], dtype=np.uint8).reshape(height, width, 4)
        return np.ascontiguousarray(rgba[:, :, :3])

    def remove(self, body: int) -> None:
        """Remove a body (a marker or a shape)."""
        self.client.removeBody(body)

    def close(self) -> None:
        """Disconnect the physics client (idempotent)."""
        try:
            self.client.disconnect()
        except p.error:
            pass


def _z_to(direction: NDArray[np.float64]) -> list[float]:
    """The quaternion ``[x, y, z, w]`` that turns the z axis onto the unit ``direction`` (3,)."""
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, direction)
    sine, cosine = float(np.linalg.norm(axis)), float(z @ direction)
    if sine < 1e-12:
        return [0.0, 0.0, 0.0, 1.0] if cosine > 0 else [1.0, 0.0, 0.0, 0.0]
    angle = np.arctan2(sine, cosine)
    vector = axis / sine * np.sin(angle / 2.0)
    return [*(float(v) for v in vector), float(np.cos(angle / 2.0))]
