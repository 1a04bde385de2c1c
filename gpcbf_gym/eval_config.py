"""What one ``gpcbf-eval`` run is: a validated, immutable :class:`EvalConfig`.

The command line (:func:`gpcbf_gym.eval_cli.config_from_argv`), a scenario file and the sweep
all end in one ``EvalConfig``; :func:`gpcbf_gym.evaluate.evaluate` takes it and nothing else. Its
fields are the options' destinations (``--mass-scale`` is ``mass_scale``; ``--no-sampled-data``
is ``sampled_data = False``), and :meth:`EvalConfig.to_argv` writes the command line that
rebuilds it, so a recorded config is also the command that reproduces its run. Where the
results go (``--out``, ``--timings``) is not part of the run and not in the config.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym

import gpcbf_gym
from gpcbf_gym.barrier import Sphere
from gpcbf_gym.constraints import ArmConstraints
from gpcbf_gym.envs.plant import BACKENDS, PlantConfig, SensingConfig, check_joint_count
from gpcbf_gym.learning.affine_gp import GAIN_KERNELS, AffineGPFitConfig
from gpcbf_gym.learning.anchored import POSTERIORS
from gpcbf_gym.learning.gp import GPFitConfig
from gpcbf_gym.robot.arms import ROBOTS
from gpcbf_gym.robot.points import control_points_from
from gpcbf_gym.safety.config import FilterConfig
from gpcbf_gym.scenarios import obstacle_entry, obstacles_text
from gpcbf_gym.shapes import Obstacle, obstacles_from
from gpcbf_gym.wrappers.safety_filter import MODES

BASELINE_CONTROLLERS = {"pid": None, "nominal": "nominal", "gp": "gp", "oracle": "oracle"}
"""Controller name -> the filter mode it runs the baseline behind (None: unfiltered)."""

GP_MODELS = ("interval", "affine")
"""``gp_model``: :class:`~gpcbf_gym.learning.GPUncertainty` or
:class:`~gpcbf_gym.learning.AffineGPUncertainty`."""

COLLECT_EPISODES = {"track": 2, "reach": 6}
"""Default ``collect_episodes`` per task. On the 2 random Reach scenarios with the largest
correction over the oracle's (benchmarks/random_scenarios.py), 6 instead of 2 lowered gp's
correction from 0.37 to 0.15-0.17 Nm (oracle 0.06-0.07) at the same N = 400."""

OUTPUT_OPTIONS = ("out", "timings")
"""``gpcbf-eval`` options that say where results go, not what runs (not in the config)."""


@dataclass(frozen=True)
class ControllerSpec:
    """A controller to evaluate: ``policy`` is ``"baseline"`` or a saved agent's path."""

    name: str
    policy: str
    mode: str | None


def parse_controllers(text: str) -> list[ControllerSpec]:
    """Parse ``pid,nominal,gp,oracle,agent:PATH[:MODE]``; raise ``ValueError`` on bad items."""
    specs = []
    for item in (part.strip() for part in text.split(",") if part.strip()):
        if item in BASELINE_CONTROLLERS:
            specs.append(ControllerSpec(item, "baseline", BASELINE_CONTROLLERS[item]))
        elif item.startswith("agent:"):
            path, _, mode = item[len("agent:") :].rpartition(":")
            if mode not in MODES:
                path, mode = item[len("agent:") :], ""
            if not path:
                raise ValueError(f"controller {item!r} needs a path: agent:PATH[:MODE]")
            name = f"agent:{Path(path).stem}" + (f"+{mode}" if mode else "")
            specs.append(ControllerSpec(name, path, mode or None))
        else:
            raise ValueError(
                f"unknown controller {item!r}: use pid, nominal, gp, oracle or agent:PATH[:MODE]"
            )
    if not specs:
        raise ValueError("no controller given")
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise ValueError(f"controllers must be distinct, got {text!r}")
    return specs


@dataclass(frozen=True)
class EvalConfig:
    """One evaluation: scenario, data and GP, filter, controllers (``gpcbf-eval``'s options).

    Attributes:
        env: environment id (``gpcbf_gym.ENV_IDS``).
        robot: the arm, a name of :data:`gpcbf_gym.robot.ROBOTS` (default ``"ur3"``).
        scenario: the scenario file the fields came from, if any (recorded, not read again).
        obstacle_center: obstacle centre in the base frame, m (None: the task's).
        obstacle_radius: obstacle radius, m, > 0 (None: the task's).
        obstacles: 1 to 16 obstacles: spheres ``(x, y, z, r)`` m (instead of the one-sphere
            fields) and shapes (:mod:`gpcbf_gym.shapes` objects or ``{"type": ...}``
            mappings, stored as objects).
        joint_limits: True: the arm's position limits as rows; ``((low, high), ...)`` rad:
            these; False: none.
        workspace: ``((x, y, z) low, (x, y, z) high)`` m the tool stays inside, or None.
        self_collision: keep the control points on non-neighbouring links apart.
        backend: the simulator, ``"pybullet"`` or ``"mujoco"``.
        plant: what the true plant adds (:class:`~gpcbf_gym.envs.plant.PlantConfig`; a
            mapping is converted), None: the rigid plant.
        sensing: what the controllers see (:class:`~gpcbf_gym.envs.plant.SensingConfig`; a
            mapping is converted), None: the true state.
        obstacle_count: Reach: spheres drawn per episode, 1 to 8.
        control_points: names of the points on the arm kept out of every obstacle
            (the arm's ``RobotSpec.control_points``; None: the tool alone).
        mass_scale: nominal inertia / true inertia, > 0.
        coriolis_scale: nominal Coriolis scale, >= 0.
        gravity_scale: fraction of gravity the nominal model knows, >= 0.
        payload: unknown payload at the tool, kg, >= 0.
        noise: acceleration noise std, rad/s^2, >= 0.
        seed: seeds the data collection and the GP fit.
        episodes: evaluation episodes (seeds ``episode_seed..episode_seed+episodes-1``), >= 1.
        episode_seed: the first evaluation episode's seed, >= 0.
        controllers: comma-separated controllers (:func:`parse_controllers`).
        smoke: short episodes and a small GP (for CI).
        uncertainty: a saved GP model file to load instead of collecting and fitting.
        k_delta: standard deviations in the GP bounds, > 0.
        cost: the filter's cost metric.
        n_train: at most this many GP training points, >= 2.
        gp_model: ``"affine"`` or ``"interval"`` (:data:`GP_MODELS`).
        collect_episodes: baseline episodes the GP learns from, >= 1 (None: per task,
            :data:`COLLECT_EPISODES`).
        sampled_data: the sampled-data obstacle row (False: the paper's continuous-time row).
        infeasible_action: the filter's action on a proven-infeasible step.
        online_window: online conditioning window, samples, >= 0.
        gain_kernel: affine GP: the input-gain kernels on the state or on the pose
            (``AffineGPFitConfig.gain_kernel``).
        posterior: affine GP: ``"exact"`` or ``"anchored"`` (the sound fast approximation,
            ``AnchoredConfig()``; :data:`~gpcbf_gym.learning.POSTERIORS`); None: the model's
            own (exact for a fit, a file's tag for a loaded model).
        iterations: rounds of Algorithm 1 iterated, >= 0.
        calibration_episodes: affine GP: held-out baseline episodes (``CALIBRATION_EXCITATION``)
            the variances are calibrated on after the fit (split conformal,
            :mod:`gpcbf_gym.learning.calibration`), >= 0; 0: none.
        screen: the filter's screen (``FilterConfig.screen``: the nominal torque checked first
            against sound looser rows, the exact posterior only where it does not pass).

    Raises:
        ValueError: naming the field, for a value out of its range (at construction, before
            anything runs).
    """

    env: str = "gpcbf_gym/UR3ObstacleTrack-v0"
    robot: str = "ur3"
    scenario: Path | None = None
    obstacle_center: tuple[float, float, float] | None = None
    obstacle_radius: float | None = None
    obstacles: tuple[Any, ...] | None = None
    obstacle_count: int = 1
    control_points: tuple[str, ...] | None = None
    joint_limits: bool | tuple[tuple[float, float], ...] = False
    workspace: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    self_collision: bool = False
    backend: str = "pybullet"
    plant: PlantConfig | None = None
    sensing: SensingConfig | None = None
    mass_scale: float = 0.8
    coriolis_scale: float = 0.9
    gravity_scale: float = 0.0
    payload: float = 0.0
    noise: float = 0.0
    seed: int = 0
    episodes: int = 1
    episode_seed: int = 0
    controllers: str = "pid,nominal,gp,oracle"
    smoke: bool = False
    uncertainty: Path | None = None
    k_delta: float = 2.0
    cost: str = FilterConfig().cost
    n_train: int = GPFitConfig().n_max
    gp_model: str = "affine"
    collect_episodes: int | None = None
    sampled_data: bool = True
    infeasible_action: str = FilterConfig().infeasible_action
    online_window: int = FilterConfig().online_window
    gain_kernel: str = AffineGPFitConfig().gain_kernel
    posterior: str | None = None
    iterations: int = 0
    calibration_episodes: int = 0
    screen: bool = FilterConfig().screen

    def __post_init__(self) -> None:
        if self.env not in gpcbf_gym.ENV_IDS:
            raise ValueError(f"env must be one of {sorted(gpcbf_gym.ENV_IDS)}, got {self.env!r}")
        parse_controllers(self.controllers)
        if self.robot not in ROBOTS:
            raise ValueError(f"robot must be one of {sorted(ROBOTS)}, got {self.robot!r}")
        if not isinstance(self.screen, bool):
            raise ValueError(f"screen must be a bool, got {self.screen!r}")
        for name, low, strict in (
            ("mass_scale", 0.0, True),
            ("coriolis_scale", 0.0, False),
            ("gravity_scale", 0.0, False),
            ("payload", 0.0, False),
            ("noise", 0.0, False),
            ("k_delta", 0.0, True),
        ):
            _check_number(name, getattr(self, name), low, strict)
        if self.obstacle_radius is not None:
            _check_number("obstacle_radius", self.obstacle_radius, 0.0, True)
        if self.obstacle_center is not None:
            if len(self.obstacle_center) != 3 or not all(
                math.isfinite(v) for v in self.obstacle_center
            ):
                raise ValueError(
                    f"obstacle_center must be 3 finite numbers, got {self.obstacle_center}"
                )
        if self.obstacles is not None:
            shapes = obstacles_from(
                "obstacles",
                [s if isinstance(s, Mapping | Obstacle) else list(s) for s in self.obstacles],
            )
            spheres = any(isinstance(s, Sphere) for s in shapes)
            if spheres and (self.obstacle_center is not None or self.obstacle_radius is not None):
                raise ValueError("give obstacles or obstacle_center/obstacle_radius, not both")
            object.__setattr__(
                self,
                "obstacles",
                tuple((*s.center, s.radius) if isinstance(s, Sphere) else s for s in shapes),
            )
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.plant is not None:
            plant = PlantConfig.of(self.plant)
            check_joint_count(plant, ROBOTS[self.robot].n_joints)
            object.__setattr__(self, "plant", None if plant.rigid else plant)
        if self.sensing is not None:
            sensing = SensingConfig.of(self.sensing)
            object.__setattr__(self, "sensing", None if sensing.exact else sensing)
        if not isinstance(self.self_collision, bool):
            raise ValueError(f"self_collision must be a bool, got {self.self_collision!r}")
        if not isinstance(self.joint_limits, bool):
            limits = tuple((float(lo), float(hi)) for lo, hi in self.joint_limits)
            ArmConstraints(joint_limits=limits)
            if len(limits) != ROBOTS[self.robot].n_joints:
                raise ValueError(
                    f"joint_limits has {len(limits)} pairs for the "
                    f"{ROBOTS[self.robot].n_joints} joints of {self.robot}"
                )
            object.__setattr__(self, "joint_limits", limits)
        if self.workspace is not None:
            corners = tuple(tuple(float(v) for v in corner) for corner in self.workspace)
            box = ArmConstraints(workspace=corners).workspace  # type: ignore[arg-type]
            object.__setattr__(self, "workspace", box)
        if self.control_points is not None:
            control_points_from(list(self.control_points), ROBOTS[self.robot])
            object.__setattr__(self, "control_points", tuple(self.control_points))
        if not (isinstance(self.obstacle_count, int) and 1 <= self.obstacle_count <= 8):
            raise ValueError(
                f"obstacle_count must be an integer in [1, 8], got {self.obstacle_count}"
            )
        if self.obstacle_count > 1 and (
            self.task != "reach" or any(not isinstance(s, Obstacle) for s in self.obstacles or ())
        ):
            raise ValueError("obstacle_count is for the reach task without spheres")
        for name, low in (("episodes", 1), ("n_train", 2), ("iterations", 0), ("episode_seed", 0)):
            if int(getattr(self, name)) < low:
                raise ValueError(f"{name} must be >= {low}, got {getattr(self, name)}")
        if int(self.calibration_episodes) < 0:
            raise ValueError(f"calibration_episodes must be >= 0, got {self.calibration_episodes}")
        if self.calibration_episodes > 0 and (
            self.gp_model != "affine" or self.uncertainty is not None
        ):
            raise ValueError(
                "calibration_episodes calibrates a fitted affine GP (gp_model='affine')"
            )
        if self.collect_episodes is not None and self.collect_episodes < 1:
            raise ValueError(f"collect_episodes must be >= 1, got {self.collect_episodes}")
        if self.gain_kernel not in GAIN_KERNELS:
            raise ValueError(f"gain_kernel must be one of {GAIN_KERNELS}, got {self.gain_kernel!r}")
        if self.posterior is not None and self.posterior not in POSTERIORS:
            raise ValueError(f"posterior must be one of {POSTERIORS}, got {self.posterior!r}")
        if self.posterior is not None and self.gp_model != "affine" and self.uncertainty is None:
            raise ValueError("posterior is an option of the affine GP (gp_model='affine')")
        if self.gp_model not in GP_MODELS:
            raise ValueError(f"gp_model must be one of {GP_MODELS}, got {self.gp_model!r}")
        self.filter_config()  # FilterConfig names the field of a bad filter option

    # -- what the run is made of -------------------------------------------------------------
    @property
    def controller_specs(self) -> list[ControllerSpec]:
        """The parsed controllers, in order."""
        return parse_controllers(self.controllers)

    @property
    def task(self) -> str:
        """``"track"`` or ``"reach"``: the environment's task."""
        return str(gym.spec(self.env).kwargs.get("task", "track"))

    def filter_config(self) -> FilterConfig:
        """The filter every filtered controller runs with."""
        return FilterConfig(
            k_delta=self.k_delta,
            cost=self.cost,
            infeasible_action=self.infeasible_action,
            sampled_data=self.sampled_data,
            online_window=self.online_window,
            screen=self.screen,
        )

    def env_kwargs(self) -> dict[str, Any]:
        """``gym.make`` keywords of the scenario (the true plant and the nominal model)."""
        kwargs: dict[str, Any] = {
            "mass_scale": self.mass_scale,
            "coriolis_scale": self.coriolis_scale,
            "gravity_scale": self.gravity_scale,
            "payload_kg": self.payload,
            "noise_std": self.noise,
        }
        if self.obstacle_center is not None:
            kwargs["obstacle_center"] = self.obstacle_center
        if self.obstacle_radius is not None:
            kwargs["obstacle_radius"] = self.obstacle_radius
        if self.obstacles is not None:
            kwargs["obstacles"] = [
                s if isinstance(s, Obstacle) else list(s) for s in self.obstacles
            ]
        if self.control_points is not None:
            kwargs["control_points"] = list(self.control_points)
        if self.joint_limits is not False:
            kwargs["joint_limits"] = (
                True if self.joint_limits is True else [list(p) for p in self.joint_limits]
            )
        if self.workspace is not None:
            kwargs["workspace"] = {"low": list(self.workspace[0]), "high": list(self.workspace[1])}
        if self.self_collision:
            kwargs["self_collision"] = True
        if self.obstacle_count != 1:
            kwargs["obstacle_count"] = self.obstacle_count
        if self.robot != "ur3":
            kwargs["robot"] = self.robot
        if self.backend != "pybullet":
            kwargs["backend"] = self.backend
        if self.plant is not None:
            kwargs["plant"] = self.plant.as_dict()
        if self.sensing is not None:
            kwargs["sensing"] = self.sensing.as_dict()
        if self.smoke:
            kwargs["episode_s"] = 1.6
        return kwargs

    def make_env(self) -> gym.Env[Any, Any]:
        """A fresh environment of the scenario."""
        return gym.make(self.env, **self.env_kwargs())

    def data_episodes(self) -> int:
        """Baseline episodes of the data collection (1 with ``smoke``)."""
        if self.smoke:
            return 1
        if self.collect_episodes is not None:
            return int(self.collect_episodes)
        return COLLECT_EPISODES.get(self.task, 2)

    # -- to and from the command line --------------------------------------------------------
    @classmethod
    def from_namespace(cls, args: argparse.Namespace) -> EvalConfig:
        """From parsed ``gpcbf-eval`` options (``--out`` and ``--timings`` are ignored).

        Raises:
            ValueError: a value out of range, or an option the config does not know.
        """
        values = {k: v for k, v in vars(args).items() if k not in OUTPUT_OPTIONS}
        values["sampled_data"] = not values.pop("no_sampled_data", False)
        unknown = set(values) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"EvalConfig has no field for options {sorted(unknown)}")
        return cls(**values)

    def to_argv(self) -> list[str]:
        """The ``gpcbf-eval`` options that rebuild this config (only those off their default;
        no ``--scenario``: the fields it gave are written out)."""
        words: list[str] = []
        default = EvalConfig()
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "scenario" or value == getattr(default, f.name):
                continue
            if f.name == "sampled_data":
                words.append("--no-sampled-data")
            elif isinstance(value, bool):
                words.append("--" + f.name.replace("_", "-"))
            elif f.name == "obstacle_center":
                words += ["--obstacle-center", ",".join(repr(float(v)) for v in value)]
            elif f.name == "obstacles":
                words += ["--obstacles", obstacles_text([obstacle_entry_of(s) for s in value])]
            elif f.name == "joint_limits":
                words += ["--joint-limits"]
                if value is not True:
                    words.append(";".join(f"{lo!r},{hi!r}" for lo, hi in value))
            elif f.name == "workspace":
                words += ["--workspace", ";".join(",".join(repr(v) for v in c) for c in value)]
            elif f.name == "control_points":
                words += ["--control-points", ",".join(value)]
            elif f.name in ("plant", "sensing"):
                words += ["--" + f.name, json.dumps(value.as_dict())]
            else:
                words += ["--" + f.name.replace("_", "-"), str(value)]
        return words

    def as_dict(self) -> dict[str, Any]:
        """Plain values (JSON): every field."""
        out = dataclasses.asdict(self)
        for key in ("scenario", "uncertainty"):
            out[key] = None if out[key] is None else str(out[key])
        for key in ("obstacle_center", "control_points"):
            if out[key] is not None:
                out[key] = list(out[key])
        if self.obstacles is not None:
            out["obstacles"] = [obstacle_entry_of(s) for s in self.obstacles]
        if not isinstance(self.joint_limits, bool):
            out["joint_limits"] = [list(p) for p in self.joint_limits]
        if self.workspace is not None:
            out["workspace"] = {"low": list(self.workspace[0]), "high": list(self.workspace[1])}
        for key in ("plant", "sensing"):
            value = getattr(self, key)
            out[key] = None if value is None else value.as_dict()
        return out


def obstacle_entry_of(stored: Any) -> Any:
    """The scenario entry of an :attr:`EvalConfig.obstacles` item (a sphere's ``(x, y, z, r)``
    or a shape object)."""
    return obstacle_entry(stored) if isinstance(stored, Obstacle) else [float(v) for v in stored]


def _check_number(name: str, value: Any, low: float, strict: bool) -> None:
    ok = isinstance(value, (int, float)) and math.isfinite(value)
    if not ok or value < low or (strict and value == low):
        relation = ">" if strict else ">="
        raise ValueError(f"{name} must be finite and {relation} {low:g}, got {value!r}")
