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
``obstacles``      1 to 8 spheres, each ``[x, y, z, r]`` or ``{"center": [x, y, z],
                   "radius": r}`` m, instead of ``obstacle_center`` / ``obstacle_radius``
                   (Reach keeps them fixed and draws start and goal clear of all)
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
with ``random:N:TASK:ROBOT`` of that arm, ``ROBOT = any`` drawing one per scenario), a JSON file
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
KNOWN |= {"obstacle_count", "episode_seed", "robot"}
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


def draw(index: int, task: str, seed: int, robot: str = "ur3") -> dict[str, Any]:
    """Random scenario ``index`` of ``task`` for draw seed ``seed`` (:data:`RANDOM_RANGES`) of
    the arm ``robot`` (``"any"``: one of ``ROBOTS`` drawn from its own seeded stream, so the
    other fields are those of the same index on any arm). The UR3's draws are the first
    release's, without a ``robot`` field."""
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
    return scenario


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
        if task != "reach" or "obstacles" in out:
            raise ValueError(f"{where}: obstacle_count is for reach scenarios without obstacles")
    if "obstacle_center" in out:
        centre = out["obstacle_center"]
        if not (isinstance(centre, Sequence) and not isinstance(centre, str) and len(centre) == 3):
            raise ValueError(f"{where}: obstacle_center must be [x, y, z] in m, got {centre!r}")
        out["obstacle_center"] = [_number(where, "obstacle_center", v) for v in centre]
    if "obstacles" in out:
        if "obstacle_center" in out or "obstacle_radius" in out:
            raise ValueError(f"{where}: give obstacles or obstacle_center/obstacle_radius")
        from gpcbf_gym.barrier import spheres_from

        try:
            spheres = spheres_from("obstacles", out["obstacles"])
        except ValueError as error:
            raise ValueError(f"{where}: {error}") from error
        out["obstacles"] = [[*s.center, s.radius] for s in spheres]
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
    the ``N`` draws once for every arm of ``ROBOTS``).

    Raises:
        ValueError: a malformed source, an invalid scenario, or two scenarios of one name.
        FileNotFoundError: a file that does not exist.
    """
    scenarios: list[dict[str, Any]] = []
    for source in (s.strip() for s in sources.split(",") if s.strip()):
        if source.startswith("random:"):
            parts = source.split(":")
            if len(parts) not in (3, 4) or not parts[1].isdigit() or parts[2] not in TASKS:
                raise ValueError(
                    f"expected random:N:TASK[:ROBOT] with TASK in {sorted(TASKS)}, got {source!r}"
                )
            from gpcbf_gym.robot.arms import ROBOTS

            arm = parts[3] if len(parts) == 4 else robot
            for name in ROBOTS if arm == "all" else (arm,):
                scenarios += [
                    validated(_own_layouts(draw(i, parts[2], seed, name), i), i)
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
    for key, (option, _) in FIELDS.items():
        if key in scenario:
            argv += [option, repr(scenario[key])]
    argv += ["--seed", str(scenario["seed"]), "--episodes", str(scenario["episodes"])]
    if "obstacle_center" in scenario:
        argv += ["--obstacle-center", ",".join(repr(v) for v in scenario["obstacle_center"])]
    if "obstacles" in scenario:
        argv += ["--obstacles", spheres_text(scenario["obstacles"])]
    if "control_points" in scenario:
        argv += ["--control-points", ",".join(scenario["control_points"])]
    if "obstacle_count" in scenario:
        argv += ["--obstacle-count", str(scenario["obstacle_count"])]
    if scenario.get("episode_seed", 0):
        argv += ["--episode-seed", str(scenario["episode_seed"])]
    return argv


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
