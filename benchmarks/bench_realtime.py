"""Real time on the worst step: the filter's per-step cost in closed loop, with its tightness.

For each scene and each training-set size N it fits the affine GP on the scene's own baseline
data (``collect``, seed 10000), then runs one held-out episode (seed 100) of the CBF-planner + PID
baseline through the filter core (``GPHOCBFFilter``: what ``SafetyFilter`` calls), timing every
call with the wall clock around ``filter`` (everything the step pays: screen, posterior, rows,
QP, report), for

* ``gp``: the filter configuration given (``--posterior``, ``--lag``, ``--screen``,
  ``--screen-after-qp``, ``--time-budget``; the defaults of
  ``FilterConfig`` and of the model otherwise), the online window fed as the wrapper feeds it;
* ``oracle``: the true model error (no GP): the row and QP floor.

Beside the gp filter, on the same states and fed the same samples, runs the **exact** posterior
filter (untimed, the reference): per step the ratio ``sigma / sigma_exact`` of each output's
``Delta(x, u)`` at the applied torque (steps the screen passed report the screen's, not a
posterior, and are left out), and each step's correction ``||u - u_nom||`` against the exact
filter's at that state.

Scenes: ``tool`` (the default Track scene, the tool point: 1 row), ``forearm`` (Track, the
default sphere and the forearm scenario's, 4 control points: 8 rows) and ``stress`` (Reach with
8 spheres drawn per episode, all 5 UR3 control points: 40 rows), ``stress_shapes`` (the stress
scene with a table and two boxes too, and the joint limits: 55 obstacle rows and 12 joint-limit
rows on the UR3; the shapes do not bind on its episode) and ``tabletop``
(``scenarios/tabletop.json``: a sphere, a table, two boxes, 4 points, the joint limits and a
workspace: 16 obstacle rows and 18 constraint rows, the table and a box binding). ``--robot``
runs them on
another arm (``tool`` and ``stress``, with all of that arm's control points; ``forearm`` is the
UR3's scene).

Per (scene, N, filter): median, p90, p99 and max per-step time after 20 warm-up steps, the same
over the steps where the filter changed the torque (and their mean split by
``SafetyReport.timings``' parts), the share of steps answered by each level
(screen levels 0 / 1 / 2, the posterior with the nominal torque accepted, a QP), steps inside,
and for gp the ratio (min, median, p90, max) and the mean correction over the exact's. Prints a
markdown table and writes JSON.

    python benchmarks/bench_realtime.py --sizes 1000         # about 6 min here
    python benchmarks/bench_realtime.py --smoke              # N = 200, 300 steps, ~1 min
    python benchmarks/bench_realtime.py --posterior anchored --sizes 1000
    python benchmarks/bench_realtime.py --robot panda --sizes 1000 --scenes tool,stress
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits
from tqdm.auto import tqdm

from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.learning import AffineGPFitConfig, AffineGPUncertainty, collect
from gpcbf_gym.learning.affine_uncertainty import fit_affine_uncertainty, with_posterior
from gpcbf_gym.robot import ROBOTS
from gpcbf_gym.safety import FilterConfig, GPHOCBFFilter
from gpcbf_gym.wrappers.safety_filter import scene_obstacles, scene_points, uncertainty_for

FOREARM_SPHERE = [0.205, 0.025, 0.24, 0.04]  # scenarios/forearm_track.json's
SCENES: dict[str, dict[str, Any]] = {
    "tool": {"task": "track"},
    "forearm": {
        "task": "track",
        "obstacles": ["track", FOREARM_SPHERE],  # "track": the Track task's default sphere
        "control_points": ["tool", "wrist", "forearm", "elbow"],
    },
    "stress": {"task": "reach", "obstacle_count": 8, "control_points": "all"},
    "stress_shapes": {
        "task": "reach",
        "obstacle_count": 8,
        "control_points": "all",
        "static": "tabletop",
        "joint_limits": True,
    },
    "tabletop": {"scenario": "scenarios/tabletop.json"},
}
"""``static: "tabletop"``: the planes and boxes of ``scenarios/tabletop.json`` (lowered to the
Reach scene: the table 3 cm above the base, the boxes on it)."""
TABLETOP_SHAPES = [
    {"type": "plane", "point": [0.0, 0.0, 0.03], "normal": [0.0, 0.0, 1.0]},
    {"type": "box", "center": [0.245, 0.112, 0.06], "half_extents": [0.03, 0.04, 0.03]},
    {"type": "box", "center": [0.3, 0.19, 0.06], "half_extents": [0.04, 0.025, 0.03]},
]
WARM_UP = 20
DATA_SEED, EPISODE_SEED = 10_000, 100


def _scene(name: str, robot: str = "ur3") -> dict[str, Any]:
    """The env keywords of scene ``name`` on ``robot`` (the Track task's default sphere and the
    arm's control points filled in)."""
    scene = dict(SCENES[name])
    if "scenario" in scene:  # a scenario file's scene (its model errors too)
        from gpcbf_gym.scenarios import env_kwargs, read_scenario

        fields = read_scenario(Path(__file__).parents[1] / scene.pop("scenario"))
        scene = {"task": fields["task"], **env_kwargs(fields)}
    if scene.pop("static", None) == "tabletop":
        scene["obstacles"] = TABLETOP_SHAPES
    if scene.get("control_points") == "all":
        scene["control_points"] = [p.name for p in ROBOTS[robot].control_points]
    if robot != "ur3":
        scene["robot"] = robot
    if "obstacles" in scene:
        default = ArmObstacleEnv(task="track").obstacle
        track = [*default.center, default.radius]
        scene["obstacles"] = [track if o == "track" else o for o in scene["obstacles"]]
    return scene


def _percentiles(values: NDArray[np.float64]) -> dict[str, float | None]:
    if len(values) == 0:
        return {"median": None, "p90": None, "p99": None, "max": None}
    return {
        "median": float(np.median(values)),
        "p90": float(np.percentile(values, 90)),
        "p99": float(np.percentile(values, 99)),
        "max": float(np.max(values)),
    }


def _fit(scene: dict[str, Any], n: int) -> AffineGPUncertainty:
    """The affine GP on at most ``n`` of the scene's baseline samples (enough episodes)."""
    env = ArmObstacleEnv(**scene)
    policy = PlannerPIDPolicy.from_env(env)
    per_episode = 2 * env.max_steps // 3  # stride 3, drift and total samples
    episodes = max(1, int(np.ceil(1.25 * n / per_episode)))
    data = collect(env, policy, episodes=episodes, stride=3, seed=DATA_SEED)
    env.close()
    return fit_affine_uncertainty(data, AffineGPFitConfig(n_max=n))


def _level(report: Any) -> str:
    if report.screened:
        return f"screen{report.screen_level}"
    return "posterior" if report.solver_status == "inactive" else "qp"


def _sigma(cov: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
    y = np.concatenate([[1.0], u])
    return np.sqrt(np.maximum(np.einsum("j,ijl,l->i", y, cov, y), 1e-300))


def _core(env: ArmObstacleEnv, source: Any, config: FilterConfig) -> GPHOCBFFilter:
    """The filter core on ``env``'s scene, as ``SafetyFilter`` builds it."""
    return GPHOCBFFilter(
        env.nominal_model,
        scene_obstacles(env),
        source,
        config,
        control_dt=env.control_dt,
        points=scene_points(env),
        constraints=env.constraints,
    )


def _episode(
    scene: dict[str, Any],
    mode: str,
    model: AffineGPUncertainty | None,
    config: FilterConfig,
    steps: int | None,
) -> dict[str, Any]:
    """One held-out episode through the filter core; with ``model``, the exact reference too."""
    env = ArmObstacleEnv(**scene)
    policy = PlannerPIDPolicy.from_env(env)
    observation, _ = env.reset(seed=EPISODE_SEED)
    source = uncertainty_for(mode, env, model)
    core = _core(env, source, config)
    reference = None
    if mode == "gp" and model is not None:
        reference = _core(env, with_posterior(model, "exact"), config)
    times, active, levels, ratios, corrections, inside = [], [], [], [], [], 0
    parts: list[dict[str, float]] = []  # the active steps' timings
    cuts = 0  # steps the time budget cut short
    limits = env.torque_scaling.limits
    total = env.max_steps if steps is None else min(steps, env.max_steps)
    for k in range(total):
        action, _ = policy.predict(observation)
        u_nom = env.torque_scaling.torque(action)
        x = env.state
        start = time.perf_counter()
        u, report = core.filter(x, u_nom)
        elapsed = time.perf_counter() - start
        if reference is not None:
            u_ref, _ = reference.filter(x, u_nom)
            corrections.append((np.linalg.norm(u - u_nom), np.linalg.norm(u_ref - u_nom)))
            if not report.screened:
                mine = core.uncertainty._last  # type: ignore[attr-defined]
                exact_posterior = reference.uncertainty._posterior(x)  # type: ignore[attr-defined]
                ratios.append(_sigma(mine[2].cov, u) / _sigma(exact_posterior.cov, u))
        observation, _, terminated, truncated, info = env.step(u / limits)
        if core.learns_online:
            core.observe(x, u, info["measured_acceleration"])
        if reference is not None and reference.learns_online:
            reference.observe(x, u, info["measured_acceleration"])
        inside += int(info["cost"] > 0.0)
        if k >= WARM_UP:
            times.append(elapsed)
            levels.append(_level(report))
            if report.intervened:
                active.append(elapsed)
                parts.append(report.timings)
            cuts += int(report.budget_cut is not None)
        if terminated or truncated:
            break
    env.close()
    times_ms = 1e3 * np.array(times)
    names = ("screen0", "screen1", "screen2", "posterior", "qp")
    out: dict[str, Any] = {
        "steps": len(times),
        "ms": _percentiles(times_ms),
        "active_steps": len(active),
        "active_ms": _percentiles(1e3 * np.array(active)),
        "active_parts_ms": {k: 1e3 * float(np.mean([p[k] for p in parts])) for k in parts[0]}
        if parts
        else {},
        "levels": {name: levels.count(name) / max(1, len(levels)) for name in names},
        "inside": inside,
        "budget_cuts": cuts,
    }
    if ratios:
        r = np.concatenate(ratios)
        out["ratio"] = {
            "min": float(r.min()),
            "median": float(np.median(r)),
            "p90": float(np.percentile(r, 90)),
            "max": float(r.max()),
        }
    if corrections:
        c = np.array(corrections)
        out["correction_Nm"] = float(c[:, 0].mean())
        out["exact_correction_Nm"] = float(c[:, 1].mean())
    return out


def _fmt(value: float | None, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| scene | N | filter | median ms | p90 | p99 | max | active steps | active p99 | "
        "active max | levels s0/s1/s2/post/qp | inside | ratio min / median / p90 | "
        "correction / exact's |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        levels = "/".join(f"{100 * v:.0f}" for v in r["levels"].values())
        ratio = r.get("ratio")
        ratio_text = (
            f"{ratio['min']:.4f} / {ratio['median']:.3f} / {ratio['p90']:.3f}" if ratio else "-"
        )
        corr = (
            f"{r['correction_Nm'] / r['exact_correction_Nm']:.3f}"
            if r.get("exact_correction_Nm")
            else "-"
        )
        lines.append(
            f"| {r['scene']} | {r['N']} | {r['filter']} | {_fmt(r['ms']['median'])} | "
            f"{_fmt(r['ms']['p90'])} | {_fmt(r['ms']['p99'])} | {_fmt(r['ms']['max'])} | "
            f"{r['active_steps']} | {_fmt(r['active_ms']['p99'])} | "
            f"{_fmt(r['active_ms']['max'])} | {levels} | {r['inside']} | {ratio_text} | {corr} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="1000,4000", help="training-set sizes N")
    parser.add_argument("--scenes", default="tool,forearm,stress", help=f"some of {list(SCENES)}")
    parser.add_argument(
        "--posterior", choices=("exact", "anchored"), default=None, help="the gp filter's"
    )
    parser.add_argument(
        "--lag", type=int, default=None, help="AnchoredConfig.lag of --posterior anchored"
    )
    parser.add_argument("--screen", choices=("on", "off"), default=None, help="FilterConfig.screen")
    parser.add_argument(
        "--screen-after-qp",
        choices=("on", "off"),
        default=None,
        help="FilterConfig.screen_after_qp",
    )
    parser.add_argument(
        "--time-budget", type=float, default=None, help="FilterConfig.time_budget_s, s"
    )
    parser.add_argument("--steps", type=int, default=None, help="control steps per episode")
    parser.add_argument("--robot", default="ur3", choices=sorted(ROBOTS), help="the arm")
    parser.add_argument("--smoke", action="store_true", help="N = 200, 300 steps, tool scene")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/bench_realtime.json"))
    args = parser.parse_args()
    sizes = [200] if args.smoke else [int(s) for s in args.sizes.split(",")]
    scenes = ["tool"] if args.smoke else args.scenes.split(",")
    unknown = set(scenes) - set(SCENES)
    if unknown:
        parser.error(f"unknown scenes {sorted(unknown)}, expected some of {list(SCENES)}")
    if args.robot != "ur3" and {"forearm", "tabletop"} & set(scenes):
        parser.error("the forearm and tabletop scenes are the UR3's: give --scenes tool,stress")
    steps = 300 if args.smoke else args.steps
    options: dict[str, Any] = {"time_budget_s": args.time_budget}
    if args.screen is not None:
        options["screen"] = args.screen == "on"
    if args.screen_after_qp is not None:
        options["screen_after_qp"] = args.screen_after_qp == "on"
    config = FilterConfig(**options)
    rows: list[dict[str, Any]] = []
    jobs = [(scene, n) for scene in scenes for n in sizes]
    with threadpool_limits(1):  # one BLAS thread on the control path, as in gpcbf-train
        for scene_name, n in tqdm(jobs, desc="scenes x N"):
            scene = _scene(scene_name, args.robot)
            model = with_posterior(_fit(scene, n), args.posterior)
            if args.lag is not None and model.approximation is not None:
                lagged = replace(model.approximation, lag=args.lag)
                model = AffineGPUncertainty(model.gp, model.k_delta, approximation=lagged)
            modes = ("gp", "oracle") if n == sizes[0] else ("gp",)  # the oracle has no N
            for mode in modes:
                result = _episode(scene, mode, model if mode == "gp" else None, config, steps)
                rows.append(
                    {"scene": scene_name, "robot": args.robot, "N": n, "filter": mode, **result}
                )
    print(_table(rows))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "command": " ".join(["python", "benchmarks/bench_realtime.py", *sys.argv[1:]]),
        "machine": {"platform": platform.platform(), "processor": platform.processor()},
        "config": {
            "screen": config.screen,
            "screen_after_qp": config.screen_after_qp,
            "time_budget_s": config.time_budget_s,
            "posterior": args.posterior or "model's",
            "lag": args.lag,
        },
        "rows": rows,
    }
    args.out.write_text(json.dumps(payload, indent=2))


if __name__ == "__main__":
    main()
