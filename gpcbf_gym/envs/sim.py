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

    def close(self) -> None:
        """Disconnect the physics client (idempotent)."""
        try:
            self.client.disconnect()
        except p.error:
            pass
