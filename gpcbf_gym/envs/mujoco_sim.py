"""The arm in MuJoCo: the second plant, behind the interface of :class:`~gpcbf_gym.envs.sim.
PyBulletSim` and :class:`~gpcbf_gym.envs.arm_sim.ArmSim`.

The model is compiled from the same resolved URDF as the arm's
:class:`~gpcbf_gym.robot.RobotModel` (held joints fixed, a payload link if any), with the fixed
links kept as bodies (so the tool frame is one) and the URDF's joint damping, friction and
armature replaced by the :class:`~gpcbf_gym.envs.plant.PlantConfig`'s (zero by default: the
rigid plant, whose mass matrix and bias forces equal Pinocchio's to rounding). Contacts are off,
as the arm's self-collision is on PyBullet; joint limits are MuJoCo's (soft) constraints from
the URDF, as PyBullet's are hard ones. The integrator is MuJoCo's semi-implicit Euler at
``physics_dt``, PyBullet's scheme: on a torque sequence without plant effects the two agree
(``tests/test_plants.py``).

Obstacles and markers are drawn at render time (MuJoCo compiles its model once; they collide
with nothing either way). ``rgb_array`` rendering needs an OpenGL context: ``MUJOCO_GL=egl`` is
the default here (headless); another value of the variable is respected.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.envs.plant import PlantConfig
from gpcbf_gym.robot._validate import positive
from gpcbf_gym.robot.arms import robot_spec
from gpcbf_gym.robot.model import GRAVITY
from gpcbf_gym.robot.spec import RobotSpec
from gpcbf_gym.robot.urdf import resolved_urdf

os.environ.setdefault("MUJOCO_GL", "egl")
import mujoco

_SLAB = (1.5, 1.5, 0.005)  # a plane drawn as a 3 m square slab 1 cm thick, as on PyBullet


class MuJoCoArm:
    """The arm's joints in a :class:`MuJoCoSim` (what :class:`~gpcbf_gym.envs.arm_sim.ArmSim`
    is on PyBullet): ``set_state``, ``state``, ``apply_torque``, ``tool_position``."""

    def __init__(self, sim: MuJoCoSim) -> None:
        self.sim = sim
        self.spec = sim.spec

    def set_state(self, q: ArrayLike, qd: ArrayLike) -> None:
        """Teleport the joints to ``q`` (n,) rad with velocity ``qd`` (n,) rad/s (the
        constraint solver's warm start cleared, so that the next step depends on the state and
        the torque applied alone)."""
        data = self.sim.data
        data.qpos[:] = np.asarray(q, dtype=np.float64)
        data.qvel[:] = np.asarray(qd, dtype=np.float64)
        data.qacc_warmstart[:] = 0.0
        mujoco.mj_forward(self.sim.model, data)

    def state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Current ``q`` (n,) rad and ``qd`` (n,) rad/s (copies)."""
        return self.sim.data.qpos.copy(), self.sim.data.qvel.copy()

    def apply_torque(self, u: ArrayLike) -> None:
        """Command joint torques ``u`` (n,) Nm for the next physics step."""
        self.sim.data.qfrc_applied[:] = np.asarray(u, dtype=np.float64)

    def tool_position(self) -> NDArray[np.float64]:
        """Tool position as MuJoCo computes it, world frame, m (for cross-checks)."""
        mujoco.mj_kinematics(self.sim.model, self.sim.data)
        return np.array(self.sim.data.xpos[self.sim.tool_body], dtype=np.float64)


class MuJoCoSim:
    """A MuJoCo model of one arm stepped at ``physics_dt`` (:class:`~gpcbf_gym.envs.sim.
    PyBulletSim`'s interface; :attr:`arm` is the arm's).

    Args:
        physics_dt: physics time step, s (> 0).
        robot: the arm (a spec or a shipped arm's name).
        payload_kg: unknown payload at the tool, kg.
        plant: joint damping, Coulomb friction and armature of the true plant.

    Raises:
        ValueError: a URDF MuJoCo cannot compile, or plant values of the wrong length.
    """

    def __init__(
        self,
        physics_dt: float,
        robot: RobotSpec | str = "ur3",
        payload_kg: float = 0.0,
        plant: PlantConfig | None = None,
    ) -> None:
        self.physics_dt = positive("physics_dt", physics_dt)
        self.spec = robot_spec(robot)
        plant = plant or PlantConfig()
        try:
            spec = mujoco.MjSpec.from_file(str(resolved_urdf(self.spec, payload_kg)))
            spec.compiler.fusestatic = False
            self.model = spec.compile()
        except (ValueError, RuntimeError) as error:
            raise ValueError(f"MuJoCo cannot compile {self.spec.name}'s URDF: {error}") from error
        model = self.model
        names = tuple(
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(model.njnt)
        )
        if names != self.spec.joints or model.nq != model.nv:
            raise ValueError(f"MuJoCo's joints {names} are not the spec's {self.spec.joints}")
        n = self.spec.n_joints
        model.opt.timestep = self.physics_dt
        model.opt.gravity[:] = GRAVITY
        model.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
        model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        model.dof_damping[:] = plant.joint_values("joint_damping", n)
        model.dof_frictionloss[:] = plant.joint_values("coulomb_friction", n)
        model.dof_armature[:] = plant.joint_values("armature", n)
        self.tool_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, self.spec.tool_frame)
        if self.tool_body < 0:
            raise ValueError(f"MuJoCo's model has no body {self.spec.tool_frame!r}")
        self.data = mujoco.MjData(model)
        self.steps = 0
        """Physics steps taken."""
        self.arm = MuJoCoArm(self)
        self._drawn: dict[int, dict[str, Any]] = {}  # body id -> geom to draw
        self._next_id = 0
        self._renderer: Any = None

    def step(self) -> None:
        """Advance the physics by one ``physics_dt``."""
        mujoco.mj_step(self.model, self.data)
        self.steps += 1

    def _add(self, geom: dict[str, Any]) -> int:
        self._next_id += 1
        self._drawn[self._next_id] = geom
        return self._next_id

    def add_marker(self, radius: float, rgba: tuple[float, float, float, float]) -> int:
        """A sphere drawn at render time; return its id."""
        return self._add(
            {
                "type": mujoco.mjtGeom.mjGEOM_SPHERE,
                "size": [radius, radius, radius],
                "pos": np.zeros(3),
                "mat": np.eye(3),
                "rgba": rgba,
            }
        )

    def add_shape(self, shape: Any, rgba: tuple[float, float, float, float]) -> int:
        """A plane (a slab behind it), box or capsule (:mod:`gpcbf_gym.shapes`) drawn at
        render time; return its id."""
        from gpcbf_gym.shapes import Box, Capsule, Plane

        if isinstance(shape, Plane):
            normal = np.array(shape.normal)
            geom = {
                "type": mujoco.mjtGeom.mjGEOM_BOX,
                "size": list(_SLAB),
                "pos": np.array(shape.point) - _SLAB[2] * normal,
                "mat": _z_onto(normal),
            }
        elif isinstance(shape, Box):
            quat = np.zeros(4)
            mujoco.mju_euler2Quat(quat, np.array(shape.rpy, dtype=np.float64), "XYZ")
            mat = np.zeros(9)
            mujoco.mju_quat2Mat(mat, quat)
            geom = {
                "type": mujoco.mjtGeom.mjGEOM_BOX,
                "size": [h + shape.radius for h in shape.half_extents],
                "pos": np.array(shape.center),
                "mat": mat.reshape(3, 3),
            }
        elif isinstance(shape, Capsule):
            a, b = np.array(shape.a), np.array(shape.b)
            length = float(np.linalg.norm(b - a))
            geom = {
                "type": mujoco.mjtGeom.mjGEOM_CAPSULE,
                "size": [shape.radius, 0.5 * length, 0.0],
                "pos": 0.5 * (a + b),
                "mat": _z_onto((b - a) / length),
            }
        else:
            raise TypeError(f"add_shape draws planes, boxes and capsules, got {shape!r}")
        return self._add({**geom, "rgba": rgba})

    def move_marker(self, body: int, position: ArrayLike) -> None:
        """Place a marker at ``position`` (3,) m."""
        self._drawn[body]["pos"] = np.asarray(position, dtype=np.float64).copy()

    def remove(self, body: int) -> None:
        """Stop drawing a marker or a shape."""
        self._drawn.pop(body, None)

    def render(
        self,
        width: int = 480,
        height: int = 360,
        target: tuple[float, float, float] = (0.15, 0.05, 0.25),
        distance: float = 0.9,
        yaw: float = 50.0,
        pitch: float = -25.0,
    ) -> NDArray[np.uint8]:
        """Headless camera image, shape ``(height, width, 3)``, uint8 (the camera as
        :meth:`~gpcbf_gym.envs.sim.PyBulletSim.render` places it).

        Raises:
            RuntimeError: if no OpenGL context can be made (``MUJOCO_GL``).
        """
        if self._renderer is None or (self._renderer.width, self._renderer.height) != (
            width,
            height,
        ):
            try:
                self._renderer = mujoco.Renderer(self.model, height, width)
            except Exception as error:  # the GL back end's own error types
                raise RuntimeError(
                    f"MuJoCo cannot render (MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}): {error}"
                ) from error
        camera = mujoco.MjvCamera()
        camera.lookat[:] = target
        camera.distance, camera.azimuth, camera.elevation = distance, yaw + 90.0, pitch
        renderer = self._renderer
        renderer.update_scene(self.data, camera)
        scene = renderer.scene
        for geom in self._drawn.values():
            if scene.ngeom >= scene.maxgeom:
                break
            mujoco.mjv_initGeom(
                scene.geoms[scene.ngeom],
                int(geom["type"]),
                np.asarray(geom["size"], dtype=np.float64),
                np.asarray(geom["pos"], dtype=np.float64),
                np.asarray(geom["mat"], dtype=np.float64).reshape(-1),
                np.asarray(geom["rgba"], dtype=np.float32),
            )
            scene.ngeom += 1
        return np.ascontiguousarray(renderer.render())

    def close(self) -> None:
        """Release the renderer (idempotent)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def _z_onto(direction: NDArray[np.float64]) -> NDArray[np.float64]:
    """(3, 3) a rotation that turns the z axis onto the unit ``direction`` (3,)."""
    quat = np.zeros(4)
    mujoco.mju_quatZ2Vec(quat, np.asarray(direction, dtype=np.float64))
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, quat)
    return mat.reshape(3, 3)
