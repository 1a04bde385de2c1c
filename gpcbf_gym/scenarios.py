"""Scenarios as data: the fields of one ``gpcbf-eval`` run, from a file, a grid or a seeded draw.

A scenario is a mapping of these fields (all optional but ``task``; defaults are
``gpcbf-eval``'s):

=================  ======================================================================
``name``           its folder in the sweep's output (default: ``<task><index:03d>``, with
                   ``<robot>-`` first for any arm but the UR3)
``task``           ``"track"`` or ``"reach"``
``robot``          the arm: a name of ``gpcbf_gym.robot.ROBOTS`` (``ur3``, the default,
                   ``ur5``, ``ur10``, ``panda``, ``z1``, ``so101``)
``mass_scale``     nominal inertia / true inertia (> 0)
``coriolis_scale`` nominal Coriolis scale (>= 0)
``gravity_scale``  fraction of gravity the nominal model knows (>= 0)
``payload``        unknown payload at the tool, kg (>= 0)
``noise``          acceleration noise std, rad/s^2 (>= 0)
``seed``           seeds the data collection and GP fit (default: the scenario's index)
``episodes``       evaluation episodes, seeds S..S+n-1 (>= 1)
``episode_seed``   S, the first evaluation episode's seed (>= 0; default 0)
``obstacle_center``  [x, y, z] m (Track; Reach draws its own per episode)
``obstacle_radius``  m (> 0)
``obstacles``      1 to 16 obstacles (at most 8 spheres): spheres ``[x, y, z, r]`` or
                   ``{"center": [x, y, z], "radius": r}`` m, and any shape as
                   ``{"type": "plane" | "box" | "capsule" | "sphere", ...}``
                   (:mod:`gpcbf_gym.shapes`); spheres given replace the task's (instead of
                   ``obstacle_center`` / ``obstacle_radius``; Reach keeps them fixed and draws
                   start and goal clear of all), the other shapes are added to the scene
``joint_limits``   ``true`` (the arm's position limits) or ``[[low, high], ...]`` rad per joint
``workspace``      ``{"low": [x, y, z], "high": [x, y, z]}`` m: the tool stays inside
``self_collision`` ``true``: the control points on non-neighbouring links stay apart
``obstacle_count``  Reach: spheres drawn per episode (1-8; one on the way, the rest flanking)
``control_points`` names of points on the arm kept out of every obstacle
                   (the arm's ``RobotSpec.control_points``; the UR3's: tool, wrist,
                   forearm, elbow, upper_arm; default: the tool alone)
=================  ======================================================================

One scenario file (a JSON object) is what ``gym.make(id, scenario=PATH)`` and
``gpcbf-eval --scenario PATH`` read (:func:`read_scenario`); explicit keywords and options
override its fields.

Sources (:func:`scenarios_from`): ``random:N:TASK`` draws ``N`` scenarios from
:data:`RANDOM_RANGES` (seeded: scenario ``i`` of a draw seed is always the same; of the UR3, or
with ``random:N:TASK:ROBOT`` of that arm, ``ROBOT = any`` drawing one per scenario;
``random:N:TASK[:ROBOT]:tabletop`` adds a table, boxes and joint limits,
:data:`TABLETOP_RANGES`; ``:mujoco`` and ``:sensed`` draw plant effects and sensing,
:data:`PLANT_RANGES`, on MuJoCo and on PyBullet), a JSON file
holds a list of scenarios, or a grid ``{"base": {...}, "grid": {field: [values, ...]}}`` (every
combination, in the order the fields are listed).
"""

from __future__ import annotations

import functools
import itertools
import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

TASKS = {"track": "gpcbf_gym/UR3ObstacleTrack-v0", "reach": "gpcbf_gym/UR3ObstacleReach-v0"}
"""Scenario ``task`` -> environment id."""

FIELDS: dict[str, tuple[str, float | None]] = {
    "mass_scale": ("--mass-scale", 0.0),
    "coriolis_scale": ("--coriolis-scale", None),
    "gravity_scale": ("--gravity-scale", None),
    "payload": ("--payload", None),
    "noise": ("--noise", None),
    "obstacle_radius": ("--obstacle-radius", 0.0),
}
"""Numeric fields: their ``gpcbf-eval`` option and an exclusive lower bound (None: >= 0)."""

KNOWN = {"name", "task", "seed", "episodes", "obstacle_center", "obstacles", "control_points"}
KNOWN |= {"obstacle_count", "episode_seed", "robot", "joint_limits", "workspace"}
KNOWN |= {"self_collision", "backend", "plant", "sensing"}
KNOWN |= set(FIELDS)

RANDOM_RANGES: dict[str, Any] = {
    "mass_scale": (0.60, 0.95),
    "coriolis_scale": (0.70, 1.00),
    "payload": (0.5, (0.1, 0.8)),
    "noise": (0.0, 0.05),
    "track_obstacle_shift": ((-0.02, -0.02, -0.03), (0.02, 0.02, 0.01)),
    "track_obstacle_radius_scale": (0.6, 1.4),
    "episodes": {"track": 1, "reach": 2},
}
"""The ranges of ``random:N`` (the useful-safety issue's): uniform nominal mass and Coriolis
scales; no payload with probability 0.5, else uniform 0.1-0.8 kg; uniform noise; on Track the
obstacle centre shifted uniformly within the box (m) and its radius scaled uniformly; Reach
draws its own goals and obstacles per episode. 1 evaluation episode on Track, 2 on Reach.

The payload and the obstacle shift are the UR3's; another arm's are scaled to it
(:func:`arm_scales`): the payload by the arm's moving mass over the UR3's (8.6 kg; the SO-101's
0.49 kg carries at most 45 g), the shift by its task size (``TaskSpace.track_depth_m``), so that
a draw asks as much of every arm. The UR3's draws are the first release's."""


PLANT_RANGES: dict[str, Any] = {
    "joint_damping": (0.0, 0.5),
    "coulomb_friction": (0.0, 1.0),
    "armature": (0.0, 0.02),
    "latency_steps": (0, 2),
    "encoder_bits": (12, 16),
    "pybullet_damping_margin": 0.8,
}
"""The plants of ``random:N:TASK[:ROBOT]:mujoco`` and ``:sensed`` (the second-plant issue's):
uniform joint damping (Nm s/rad), Coulomb friction (Nm; scaled by the arm's torque limits over
the UR3's wrist's 12 Nm) and, on MuJoCo, armature (kg m^2); sensing by encoders of ``2^b``
counts/rev (``b`` uniform integer), velocities by filtered differences and a latency of
uniform integer steps. On PyBullet (``:sensed``) no armature, and the damping at most
``pybullet_damping_margin`` of the largest its explicit step keeps stable on the arm. Drawn
from their own stream: the other fields are the sphere draw's."""


def arm_scales(robot: str) -> tuple[float, float]:
    """``(mass, size)``: the arm's moving mass (every link after the base, kg) and its Track
    depth, each over the UR3's; ``(1.0, 1.0)`` for the UR3."""
    if robot == "ur3":
        return 1.0, 1.0
    return _moving_mass(robot) / _moving_mass("ur3"), _track_depth(robot) / _track_depth("ur3")


@functools.cache
def _moving_mass(robot: str) -> float:
    from gpcbf_gym.robot import RobotModel

    model = RobotModel(robot).model
    return float(sum(model.inertias[i].mass for i in range(1, model.njoints)))


def _track_depth(robot: str) -> float:
    from gpcbf_gym.robot.arms import ROBOTS

    return ROBOTS[robot].tasks.track_depth_m


TABLETOP_RANGES: dict[str, Any] = {
    "track_table_above_bottom_m": (0.005, 0.025),
    "reach_table_height_m": (0.0, 0.03),
    "boxes": 2,
    "track_box_offset_m": (0.06, 0.10),
    "reach_box_offset_m": (0.08, 0.18),
    "box_half_extent_m": (0.02, 0.04),
}
"""The shapes of ``random:N:TASK:tabletop`` (UR3 sizes, scaled by :func:`arm_scales`' size): a
table plane (Track: above the path's lowest point by the first range, so the path goes through
it; Reach: at the height of the second range, under the draws' starts and goals), and
``boxes`` boxes resting on it, yawed at random, with uniform half-extents, centred at a uniform
distance from the path's vertical (Track) or from the home tool position (Reach) in a uniform
direction; joint limits on. Drawn from their own stream: the other fields are the sphere
draw's."""


def draw(
    index: int, task: str, seed: int, robot: str = "ur3", scene: str = "spheres"
) -> dict[str, Any]:
    """Random scenario ``index`` of ``task`` for draw seed ``seed`` (:data:`RANDOM_RANGES`) of
    the arm ``robot`` (``"any"``: one of ``ROBOTS`` drawn from its own seeded stream, so the
    other fields are those of the same index on any arm); ``scene="tabletop"`` adds a table,
    boxes and the joint limits (:data:`TABLETOP_RANGES`). The UR3's sphere draws are the first
    release's, without a ``robot`` field."""
    if scene not in SCENES:
        raise ValueError(f"scene must be one of {SCENES}, got {scene!r}")
    from gpcbf_gym.robot.arms import ROBOTS

    if task not in TASKS:
        raise ValueError(f"task must be one of {sorted(TASKS)}, got {task!r}")
    if robot == "any":
        names = sorted(ROBOTS)
        robot = names[int(np.random.default_rng([seed, index, 2]).integers(len(names)))]
    if robot not in ROBOTS:
        raise ValueError(f"robot must be 'any' or one of {sorted(ROBOTS)}, got {robot!r}")
    rng = np.random.default_rng([seed, index, 0 if task == "track" else 1])
    r = RANDOM_RANGES
    mass, size = arm_scales(robot)
    scenario: dict[str, Any] = {
        "name": f"{task}{index:03d}",
        "task": task,
        "mass_scale": round(float(rng.uniform(*r["mass_scale"])), 3),
        "coriolis_scale": round(float(rng.uniform(*r["coriolis_scale"])), 3),
        "payload": 0.0
        if rng.random() < r["payload"][0]
        else round(float(rng.uniform(*r["payload"][1])) * mass, 3),
        "noise": round(float(rng.uniform(*r["noise"])), 4),
        "seed": int(index),
        "episodes": r["episodes"][task],
    }
    if task == "track":
        from gpcbf_gym.envs.tasks import TrackTask  # the task's own obstacle, lazily
        from gpcbf_gym.robot import RobotModel

        default = TrackTask(RobotModel(robot)).obstacle
        shift = rng.uniform(*r["track_obstacle_shift"]) * size
        scenario["obstacle_center"] = [round(float(v), 4) for v in default.center_array + shift]
        scale = rng.uniform(*r["track_obstacle_radius_scale"])
        scenario["obstacle_radius"] = round(float(default.radius * scale), 4)
    if robot != "ur3":
        scenario["robot"] = robot
        scenario["name"] = f"{robot}-{task}{index:03d}"
    if scene == "tabletop":
        scenario["obstacles"] = _tabletop(index, task, seed, robot, size)
        scenario["joint_limits"] = True
        scenario["name"] = scenario["name"].replace(task, f"tabletop-{task}", 1)
        if task == "track":  # the sphere joins the shapes (one list of obstacles)
            centre, radius = scenario.pop("obstacle_center"), scenario.pop("obstacle_radius")
            scenario["obstacles"].insert(0, [*centre, radius])
    if scene in ("mujoco", "sensed"):
        scenario.update(_plant(index, task, seed, robot, scene))
        scenario["name"] = scenario["name"].replace(task, f"{scene}-{task}", 1)
    return scenario


def _plant(index: int, task: str, seed: int, robot: str, scene: str) -> dict[str, Any]:
    """The backend, plant and sensing of a ``mujoco`` or ``sensed`` draw (:data:`PLANT_RANGES`)."""
    from gpcbf_gym.envs.plant import explicit_damping_bound
    from gpcbf_gym.robot.arms import ROBOTS

    spec = ROBOTS[robot]
    rng = np.random.default_rng([seed, index, 5 if task == "track" else 6])
    r = PLANT_RANGES
    damping = float(rng.uniform(*r["joint_damping"]))
    friction = float(rng.uniform(*r["coulomb_friction"])) * float(spec.torque_limits[-1]) / 12.0
    armature = float(rng.uniform(*r["armature"]))
    latency = int(rng.integers(r["latency_steps"][0], r["latency_steps"][1] + 1))
    bits = int(rng.integers(r["encoder_bits"][0], r["encoder_bits"][1] + 1))
    plant: dict[str, Any] = {
        "joint_damping": round(damping, 4),
        "coulomb_friction": round(friction, 4),
    }
    if scene == "mujoco":
        plant["armature"] = round(armature, 5)
    else:  # PyBullet's explicit damping, at the env's default step (500 Hz, no substeps)
        bound = r["pybullet_damping_margin"] * explicit_damping_bound(spec, 1.0 / 500.0)
        plant["joint_damping"] = round(min(damping, bound), 4)
    return {
        "backend": "mujoco" if scene == "mujoco" else "pybullet",
        "plant": plant,
        "sensing": {
            "encoder_counts_per_rev": 2**bits,
            "velocity": "difference",
            "latency_steps": latency,
        },
    }


SCENES = ("spheres", "tabletop", "mujoco", "sensed")
"""The scenes of a random draw: the spheres alone, with a table and boxes, or the spheres on a
plant with friction, damping (and armature on MuJoCo) seen through sensors."""


def _tabletop(index: int, task: str, seed: int, robot: str, size: float) -> list[dict[str, Any]]:
    """The table and boxes of a tabletop draw (:data:`TABLETOP_RANGES`), as scenario entries."""
    from gpcbf_gym.robot import RobotModel
    from gpcbf_gym.robot.arms import ROBOTS

    spec = ROBOTS[robot]
    rng = np.random.default_rng([seed, index, 3 if task == "track" else 4])
    r = TABLETOP_RANGES
    home = RobotModel(spec).tool_position(spec.home_array)
    if task == "track":
        bottom = home[2] - spec.tasks.track_depth_m
        table = bottom + rng.uniform(*r["track_table_above_bottom_m"]) * size
        offsets = r["track_box_offset_m"]
    else:
        table = rng.uniform(*r["reach_table_height_m"]) * size
        offsets = r["reach_box_offset_m"]
    entries: list[dict[str, Any]] = [
        {"type": "plane", "point": [0.0, 0.0, round(float(table), 4)], "normal": [0.0, 0.0, 1.0]}
    ]
    for _ in range(r["boxes"]):
        low, high = r["box_half_extent_m"]
        half = rng.uniform(low, high, 3) * size
        angle = rng.uniform(0.0, 2.0 * np.pi)
        distance = rng.uniform(*offsets) * size
        centre = home[:2] + distance * np.array([np.cos(angle), np.sin(angle)])
        entries.append(
            {
                "type": "box",
                "center": [round(float(v), 4) for v in (*centre, table + half[2])],
                "half_extents": [round(float(v), 4) for v in half],
                "rpy": [0.0, 0.0, round(float(rng.uniform(-np.pi, np.pi)), 4)],
            }
        )
    return entries


def _own_layouts(scenario: dict[str, Any], index: int) -> dict[str, Any]:
    """A ``random:N:reach`` scenario evaluated on its own episodes: seeds ``episodes * index``
    onwards, so that every scenario meets other goals and obstacles (Reach draws them from the
    episode seed; with seeds 0..n-1 everywhere, N scenarios would share n layouts).
    :func:`draw` itself keeps seeds from 0: ``benchmarks/random_scenarios.py``'s recorded runs."""
    if scenario["task"] == "reach":
        scenario["episode_seed"] = scenario["episodes"] * index
    return scenario


def validated(scenario: Mapping[str, Any], index: int) -> dict[str, Any]:
    """``scenario`` checked and completed (``name``, ``seed``).

    Raises:
        ValueError: naming the scenario and the field, for an unknown field or a bad value.
    """
    where = f"scenario {index}"
    if not isinstance(scenario, Mapping):
        raise ValueError(f"{where}: expected a mapping of fields, got {type(scenario).__name__}")
    unknown = sorted(set(scenario) - KNOWN)
    if unknown:
        raise ValueError(f"{where}: unknown fields {unknown}; known: {sorted(KNOWN)}")
    out = dict(scenario)
    task = out.get("task")
    if task not in TASKS:
        raise ValueError(f"{where}: task must be one of {sorted(TASKS)}, got {task!r}")
    from gpcbf_gym.robot.arms import ROBOTS

    robot = out.get("robot", "ur3")
    if robot not in ROBOTS:
        raise ValueError(f"{where}: robot must be one of {sorted(ROBOTS)}, got {robot!r}")
    prefix = "" if robot == "ur3" else f"{robot}-"
    name = out.setdefault("name", f"{prefix}{task}{index:03d}")
    if not (isinstance(name, str) and name and all(c.isalnum() or c in "-_." for c in name)):
        raise ValueError(f"{where}: name must be letters, digits, '-', '_', '.'; got {name!r}")
    for key, (_, above) in FIELDS.items():
        if key in out:
            value = _number(where, key, out[key])
            if (above is None and value < 0.0) or (above is not None and value <= above):
                bound = ">= 0" if above is None else f"> {above}"
                raise ValueError(f"{where}: {key} must be {bound}, got {value}")
            out[key] = value
    for key, least in (("seed", 0), ("episodes", 1)):
        value = out.setdefault(key, index if key == "seed" else 1)
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise ValueError(f"{where}: {key} must be an integer >= {least}, got {value!r}")
    if "episode_seed" in out:
        first = out["episode_seed"]
        if isinstance(first, bool) or not isinstance(first, int) or first < 0:
            raise ValueError(f"{where}: episode_seed must be an integer >= 0, got {first!r}")
    if "obstacle_count" in out:
        count = out["obstacle_count"]
        if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= 8:
            raise ValueError(f"{where}: obstacle_count must be an integer in [1, 8], got {count!r}")
        if task != "reach" or _has_spheres(out.get("obstacles", [])):
            raise ValueError(f"{where}: obstacle_count is for reach scenarios without spheres")
    if "obstacle_center" in out:
        centre = out["obstacle_center"]
        if not (isinstance(centre, Sequence) and not isinstance(centre, str) and len(centre) == 3):
            raise ValueError(f"{where}: obstacle_center must be [x, y, z] in m, got {centre!r}")
        out["obstacle_center"] = [_number(where, "obstacle_center", v) for v in centre]
    if "obstacles" in out:
        from gpcbf_gym.shapes import obstacles_from

        try:
            shapes = obstacles_from("obstacles", out["obstacles"])
        except ValueError as error:
            raise ValueError(f"{where}: {error}") from error
        out["obstacles"] = [obstacle_entry(s) for s in shapes]
        if _has_spheres(out["obstacles"]) and (
            "obstacle_center" in out or "obstacle_radius" in out
        ):
            raise ValueError(
                f"{where}: give spheres in obstacles or obstacle_center/obstacle_radius"
            )
    _constraint_fields(out, where, ROBOTS[robot].n_joints)
    _plant_fields(out, where, ROBOTS[robot].n_joints)
    if "control_points" in out:
        from gpcbf_gym.robot.points import control_points_from

        names = out["control_points"]
        if not (isinstance(names, list) and all(isinstance(n, str) for n in names)):
            raise ValueError(f"{where}: control_points must be a list of names, got {names!r}")
        try:
            control_points_from(names, ROBOTS[robot])
        except ValueError as error:
            raise ValueError(f"{where}: {error}") from error
    return out


def _plant_fields(out: dict[str, Any], where: str, n_joints: int) -> None:
    """Check ``backend``, ``plant`` and ``sensing`` (:mod:`gpcbf_gym.envs.plant`) in place,
    each mapping stored as its config's plain values."""
    from gpcbf_gym.envs.plant import BACKENDS, PlantConfig, SensingConfig, check_joint_count

    if "backend" in out and out["backend"] not in BACKENDS:
        raise ValueError(f"{where}: backend must be one of {BACKENDS}, got {out['backend']!r}")
    try:
        if "plant" in out:
            plant = PlantConfig.of(out["plant"])
            check_joint_count(plant, n_joints)
            out["plant"] = plant.as_dict()
        if "sensing" in out:
            out["sensing"] = SensingConfig.of(out["sensing"]).as_dict()
    except ValueError as error:
        raise ValueError(f"{where}: {error}") from error


def obstacle_entry(shape: Any) -> Any:
    """A scenario file's entry of an obstacle: ``[x, y, z, r]`` for a sphere (the first
    release's form), the shape's ``{"type": ...}`` mapping for any other."""
    from gpcbf_gym.barrier import Sphere
    from gpcbf_gym.shapes import shape_dict

    if isinstance(shape, Sphere):
        return [*shape.center, shape.radius]
    return shape_dict(shape)


def _has_spheres(entries: Sequence[Any]) -> bool:
    """Whether validated obstacle entries hold a sphere (a list, or a ``sphere`` mapping)."""
    return any(not isinstance(e, Mapping) or e.get("type", "sphere") == "sphere" for e in entries)


def _constraint_fields(out: dict[str, Any], where: str, n_joints: int) -> None:
    """Check and normalise ``joint_limits``, ``workspace`` and ``self_collision`` in place."""
    if "joint_limits" in out:
        limits = out["joint_limits"]
        if not isinstance(limits, bool):
            if not (isinstance(limits, list) and len(limits) == n_joints):
                raise ValueError(
                    f"{where}: joint_limits must be true or {n_joints} [low, high] pairs, got "
                    f"{limits!r}"
                )
            pairs = []
            for pair in limits:
                if not (isinstance(pair, list) and len(pair) == 2):
                    raise ValueError(f"{where}: each joint limit is [low, high], got {pair!r}")
                pairs.append([_number(where, "joint_limits", v) for v in pair])
            out["joint_limits"] = pairs
    if "workspace" in out:
        box = out["workspace"]
        if not (isinstance(box, Mapping) and set(box) == {"low", "high"}):
            raise ValueError(f"{where}: workspace must be {{'low': [x, y, z], 'high': [x, y, z]}}")
        corners = {}
        for key in ("low", "high"):
            corner = box[key]
            if not (isinstance(corner, list) and len(corner) == 3):
                raise ValueError(f"{where}: workspace {key} must be [x, y, z], got {corner!r}")
            corners[key] = [_number(where, "workspace", v) for v in corner]
        out["workspace"] = corners
    if "self_collision" in out and not isinstance(out["self_collision"], bool):
        raise ValueError(f"{where}: self_collision must be true or false")
    if any(key in out for key in ("joint_limits", "workspace")):
        from gpcbf_gym.constraints import ArmConstraints

        try:
            ArmConstraints(
                joint_limits=None
                if out.get("joint_limits") in (None, True, False)
                else out["joint_limits"],
                workspace=None
                if "workspace" not in out
                else (out["workspace"]["low"], out["workspace"]["high"]),
            )
        except ValueError as error:
            raise ValueError(f"{where}: {error}") from error


def _number(where: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{where}: {key} must be a number, got {value!r}")
    if not np.isfinite(value):
        raise ValueError(f"{where}: {key} must be finite, got {value}")
    return float(value)


def read_scenarios(path: str | Path) -> list[dict[str, Any]]:
    """The scenarios of a JSON file: a list of scenarios, or a grid (module docstring).

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file is not JSON of either shape, or a scenario is invalid.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{path} is not valid JSON: {error}") from error
    if isinstance(data, Mapping) and "grid" in data:
        base, grid = data.get("base", {}), data["grid"]
        if not isinstance(base, Mapping) or not isinstance(grid, Mapping) or not grid:
            raise ValueError(f"{path}: a grid needs 'grid': {{field: [values]}} and a 'base'")
        for key, values in grid.items():
            if not isinstance(values, list) or not values:
                raise ValueError(f"{path}: grid field {key!r} needs a non-empty list of values")
        combos = itertools.product(*grid.values())
        raw = [{**base, **dict(zip(grid, combo, strict=True))} for combo in combos]
    elif isinstance(data, list):
        raw = data
    else:
        raise ValueError(f"{path}: expected a list of scenarios or a {{'grid': ...}} object")
    return [validated(s, i) for i, s in enumerate(raw)]


def scenarios_from(sources: str, seed: int = 0, robot: str = "ur3") -> list[dict[str, Any]]:
    """Scenarios of comma-separated sources: ``random:N:TASK[:ROBOT]`` and JSON file paths;
    ``robot`` is the arm of the random sources that name none (a name, ``any``, or ``all``:
    ``random:N:TASK[:ROBOT]:tabletop`` draws the tabletop scene;
    the ``N`` draws once for every arm of ``ROBOTS``).

    Raises:
        ValueError: a malformed source, an invalid scenario, or two scenarios of one name.
        FileNotFoundError: a file that does not exist.
    """
    scenarios: list[dict[str, Any]] = []
    for source in (s.strip() for s in sources.split(",") if s.strip()):
        if source.startswith("random:"):
            parts = source.split(":")
            scene = "spheres"
            if len(parts) > 3 and parts[-1] in SCENES:
                scene = parts.pop()
            if len(parts) not in (3, 4) or not parts[1].isdigit() or parts[2] not in TASKS:
                raise ValueError(
                    f"expected random:N:TASK[:ROBOT][:SCENE] with TASK in {sorted(TASKS)} and "
                    f"SCENE in {SCENES}, got {source!r}"
                )
            from gpcbf_gym.robot.arms import ROBOTS

            arm = parts[3] if len(parts) == 4 else robot
            for name in ROBOTS if arm == "all" else (arm,):
                scenarios += [
                    validated(_own_layouts(draw(i, parts[2], seed, name, scene), i), i)
                    for i in range(int(parts[1]))
                ]
        else:
            scenarios += read_scenarios(source)
    if not scenarios:
        raise ValueError(f"no scenarios in {sources!r}")
    names = [s["name"] for s in scenarios]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"scenario names must be unique; repeated: {twice}")
    return scenarios


def scenario_options(scenario: Mapping[str, Any]) -> list[str]:
    """The ``gpcbf-eval`` options of a validated scenario (``--env`` and its fields)."""
    argv = ["--env", TASKS[scenario["task"]]]
    if "robot" in scenario:
        argv += ["--robot", scenario["robot"]]
    if "backend" in scenario:
        argv += ["--backend", scenario["backend"]]
    for key in ("plant", "sensing"):
        if key in scenario:
            argv += [f"--{key}", json.dumps(scenario[key])]
    for key, (option, _) in FIELDS.items():
        if key in scenario:
            argv += [option, repr(scenario[key])]
    argv += ["--seed", str(scenario["seed"]), "--episodes", str(scenario["episodes"])]
    if "obstacle_center" in scenario:
        argv += ["--obstacle-center", ",".join(repr(v) for v in scenario["obstacle_center"])]
    if "obstacles" in scenario:
        argv += ["--obstacles", obstacles_text(scenario["obstacles"])]
    limits = scenario.get("joint_limits", False)
    if limits is True:
        argv += ["--joint-limits"]
    elif limits:
        argv += ["--joint-limits", ";".join(f"{lo!r},{hi!r}" for lo, hi in limits)]
    if "workspace" in scenario:
        box = scenario["workspace"]
        argv += [
            "--workspace",
            ";".join(",".join(repr(v) for v in box[k]) for k in ("low", "high")),
        ]
    if scenario.get("self_collision", False):
        argv += ["--self-collision"]
    if "control_points" in scenario:
        argv += ["--control-points", ",".join(scenario["control_points"])]
    if "obstacle_count" in scenario:
        argv += ["--obstacle-count", str(scenario["obstacle_count"])]
    if scenario.get("episode_seed", 0):
        argv += ["--episode-seed", str(scenario["episode_seed"])]
    return argv


def obstacles_text(entries: Sequence[Any]) -> str:
    """``gpcbf-eval --obstacles`` text of scenario entries: :func:`spheres_text` when all are
    spheres' ``[x, y, z, r]``, else the entries as JSON."""
    if all(not isinstance(e, Mapping) for e in entries):
        return spheres_text(entries)
    return json.dumps([e if isinstance(e, Mapping) else [float(v) for v in e] for e in entries])


def parse_obstacles(text: str) -> list[Any]:
    """Inverse of :func:`obstacles_text`: a JSON list, or ``X,Y,Z,R;...`` spheres.

    Raises:
        ValueError: text that is neither.
    """
    if text.strip().startswith("["):
        try:
            entries = json.loads(text)
        except json.JSONDecodeError as error:
            raise ValueError(f"--obstacles is not valid JSON: {error}") from error
        if not isinstance(entries, list):
            raise ValueError(f"--obstacles JSON must be a list of entries, got {entries!r}")
        return entries
    return parse_spheres(text)


def spheres_text(spheres: Sequence[Sequence[float]]) -> str:
    """``gpcbf-eval --obstacles`` text of ``[x, y, z, r]`` lists: ``X,Y,Z,R;X,Y,Z,R``."""
    return ";".join(",".join(repr(float(v)) for v in sphere) for sphere in spheres)


def parse_spheres(text: str) -> list[list[float]]:
    """Inverse of :func:`spheres_text` (``X,Y,Z,R`` per sphere, ``;`` between them).

    Raises:
        ValueError: a sphere that is not four numbers.
    """
    spheres = []
    for part in (p.strip() for p in text.split(";") if p.strip()):
        values = part.split(",")
        if len(values) != 4:
            raise ValueError(f"each obstacle is X,Y,Z,R (m), got {part!r}")
        spheres.append([float(v) for v in values])
    return spheres


def eval_argv(
    scenario: Mapping[str, Any], controllers: str, extra: Sequence[str] = ()
) -> list[str]:
    """The ``gpcbf-eval`` command line of a validated scenario (without ``--out``)."""
    options = scenario_options(scenario)
    return [*options[:2], "--controllers", controllers, *options[2:], *extra]


ENV_KWARGS = {
    "mass_scale": "mass_scale",
    "coriolis_scale": "coriolis_scale",
    "gravity_scale": "gravity_scale",
    "payload": "payload_kg",
    "noise": "noise_std",
    "obstacle_center": "obstacle_center",
    "obstacle_radius": "obstacle_radius",
    "obstacles": "obstacles",
    "control_points": "control_points",
    "obstacle_count": "obstacle_count",
    "robot": "robot",
    "joint_limits": "joint_limits",
    "workspace": "workspace",
    "self_collision": "self_collision",
    "backend": "backend",
    "plant": "plant",
    "sensing": "sensing",
}
"""Scenario field -> :class:`~gpcbf_gym.envs.ArmObstacleEnv` keyword (the env's part of a
scenario; ``seed``, ``episodes`` and ``name`` belong to the evaluation)."""


def read_scenario(source: str | os.PathLike[str] | Mapping[str, Any]) -> dict[str, Any]:
    """One validated scenario: a mapping, or the path of a JSON file holding one object.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not JSON, not one object, or an invalid field (named).
    """
    if isinstance(source, Mapping):
        return validated(source, 0)
    path = Path(source)
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{path} is not valid JSON: {error}") from error
    if not isinstance(data, Mapping) or "grid" in data:
        raise ValueError(f"{path}: expected one scenario (a JSON object of its fields)")
    try:
        return validated(data, 0)
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from error


def env_kwargs(scenario: Mapping[str, Any]) -> dict[str, Any]:
    """The :class:`~gpcbf_gym.envs.ArmObstacleEnv` keywords of a validated scenario."""
    return {ENV_KWARGS[k]: scenario[k] for k in ENV_KWARGS if k in scenario}
