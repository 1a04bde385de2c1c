"""The true arm inside PyBullet: a torque-controlled multibody with the URDF's own inertias.

Set-up that makes PyBullet integrate exactly ``M(q) qdd + C(q, qd) qd + G(q) = u``:
inertias from the file (``URDF_USE_INERTIA_FROM_FILE``; otherwise PyBullet recomputes them from
the collision meshes), fixed base, default velocity motors disabled, all damping zero.

A :class:`~gpcbf_gym.envs.plant.PlantConfig` adds what PyBullet can express: joint damping
(PyBullet's, an explicit ``-d qd`` torque: refused where ``dt d`` reaches the arm's smallest
inertia at home, where explicit damping is unstable) and Coulomb friction (the velocity motor
held at zero speed with a maximum force of ``f``, beside the commanded torque). It has no rotor
inertia: an armature is refused (``backend="mujoco"`` has one).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.envs.plant import PlantConfig, explicit_damping_bound
from gpcbf_gym.envs.sim import PyBulletSim, p
from gpcbf_gym.robot.arms import robot_spec
from gpcbf_gym.robot.spec import RobotSpec
from gpcbf_gym.robot.urdf import resolved_urdf


class ArmSim:
    """An arm's body in a :class:`PyBulletSim`, loaded from the same resolved URDF as its
    :class:`~gpcbf_gym.robot.RobotModel` (held joints fixed).

    Args:
        sim: the simulator to load into.
        robot: the arm (a spec or a shipped arm's name; default the UR3).
        payload_kg: unknown payload at the tool frame, kg (part of the true plant only).
        plant: joint damping and Coulomb friction of the true plant (module docstring).

    Raises:
        ValueError: an armature, or a damping too large for PyBullet's explicit step.
    """

    def __init__(
        self,
        sim: PyBulletSim,
        robot: RobotSpec | str = "ur3",
        payload_kg: float = 0.0,
        plant: PlantConfig | None = None,
    ) -> None:
        self.sim = sim
        self.spec = robot_spec(robot)
        plant = plant or PlantConfig()
        n = self.spec.n_joints
        if np.any(plant.joint_values("armature", n) > 0.0):
            raise ValueError("PyBullet has no rotor inertia: an armature needs backend='mujoco'")
        damping = plant.joint_values("joint_damping", n)
        friction = plant.joint_values("coulomb_friction", n)
        if np.any(damping > 0.0):
            bound = explicit_damping_bound(self.spec, sim.physics_dt)
            if damping.max() >= bound:
                raise ValueError(
                    f"joint damping {damping.max():g} Nm s/rad is too large for PyBullet's "
                    f"explicit step of {sim.physics_dt:g} s on {self.spec.name} (stable below "
                    f"{bound:.3g}): use backend='mujoco', whose damping is implicit"
                )
        client = sim.client
        self.body = client.loadURDF(
            str(resolved_urdf(self.spec, payload_kg)),
            useFixedBase=True,
            flags=p.URDF_USE_INERTIA_FROM_FILE,
        )
        index_of = {
            client.getJointInfo(self.body, j)[1].decode(): j
            for j in range(client.getNumJoints(self.body))
        }
        link_of = {
            client.getJointInfo(self.body, j)[12].decode(): j
            for j in range(client.getNumJoints(self.body))
        }
        self.joint_indices = [index_of[name] for name in self.spec.joints]
        self.tool_link = link_of[self.spec.tool_frame]
        for link in range(-1, client.getNumJoints(self.body)):
            client.changeDynamics(
                self.body, link, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0
            )
        for index, d in zip(self.joint_indices, damping, strict=True):
            client.changeDynamics(self.body, index, jointDamping=float(d))
        client.setJointMotorControlArray(  # off, or holding zero speed up to the friction
            self.body,
            self.joint_indices,
            p.VELOCITY_CONTROL,
            targetVelocities=[0.0] * n,
            forces=[float(f) for f in friction],
        )
        self._state: tuple[int, NDArray[np.float64], NDArray[np.float64]] | None = None

    def set_state(self, q: ArrayLike, qd: ArrayLike) -> None:
        """Teleport the joints to ``q`` (n,) rad with velocity ``qd`` (n,) rad/s."""
        for index, angle, rate in zip(
            self.joint_indices, np.asarray(q), np.asarray(qd), strict=True
        ):
            self.sim.client.resetJointState(self.body, index, float(angle), float(rate))
        self._state = None

    def state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Current ``q`` (n,) rad and ``qd`` (n,) rad/s (copies). Read from PyBullet once per
        physics step (an env step asks several times: before and after the step, for the
        observation and for a filter); :meth:`set_state` and every
        :meth:`PyBulletSim.step` make the next call read again."""
        cached = self._state
        if cached is None or cached[0] != self.sim.steps:
            states = self.sim.client.getJointStates(self.body, self.joint_indices)
            q = np.array([s[0] for s in states], dtype=np.float64)
            qd = np.array([s[1] for s in states], dtype=np.float64)
            cached = self._state = (self.sim.steps, q, qd)
        return cached[1].copy(), cached[2].copy()

    def apply_torque(self, u: ArrayLike) -> None:
        """Command joint torques ``u`` (n,) Nm for the next physics step."""
        self.sim.client.setJointMotorControlArray(
            self.body, self.joint_indices, p.TORQUE_CONTROL, forces=list(np.asarray(u, float))
        )

    def tool_position(self) -> NDArray[np.float64]:
        """Tool position as PyBullet computes it, world frame, m (for cross-checks)."""
        state = self.sim.client.getLinkState(self.body, self.tool_link, computeForwardKinematics=1)
        return np.array(state[4], dtype=np.float64)
