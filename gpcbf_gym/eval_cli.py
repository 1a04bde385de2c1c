"""The ``gpcbf-eval`` command line: its options in groups (scene, model error, run, filter, GP,
output) and :func:`config_from_argv`, which parses them into an
:class:`~gpcbf_gym.eval_config.EvalConfig`. No work here: :func:`gpcbf_gym.evaluate.evaluate`
runs a config."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gpcbf_gym
from gpcbf_gym.cli_errors import json_object
from gpcbf_gym.envs.plant import BACKENDS
from gpcbf_gym.eval_config import GP_MODELS, EvalConfig
from gpcbf_gym.learning.affine_gp import GAIN_KERNELS, AffineGPFitConfig
from gpcbf_gym.learning.anchored import POSTERIORS
from gpcbf_gym.learning.gp import GPFitConfig
from gpcbf_gym.robot.arms import ROBOTS
from gpcbf_gym.safety.config import (
    COST_METRICS,
    INFEASIBLE_ACTIONS,
    FilterConfig,
)
from gpcbf_gym.scenarios import parse_obstacles, read_scenario, scenario_options

DESCRIPTION = "Run Algorithm 1 end to end on a scenario and compare controllers."


def _vector3(text: str) -> tuple[float, float, float]:
    values = tuple(float(v) for v in text.split(","))
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z, got {text!r}")
    return values[0], values[1], values[2]


def _obstacles(text: str) -> tuple[Any, ...]:
    try:
        return tuple(
            entry if isinstance(entry, dict) else tuple(entry) for entry in parse_obstacles(text)
        )
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from error


def _joint_limits(text: str) -> tuple[tuple[float, float], ...]:
    pairs = []
    for part in (p for p in text.split(";") if p.strip()):
        values = part.split(",")
        if len(values) != 2:
            raise argparse.ArgumentTypeError(f"each joint limit is LOW,HIGH (rad), got {part!r}")
        pairs.append((float(values[0]), float(values[1])))
    return tuple(pairs)


def _workspace(text: str) -> tuple[tuple[float, float, float], ...]:
    corners = [c for c in text.split(";") if c.strip()]
    if len(corners) != 2:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z;X,Y,Z (low;high, m), got {text!r}")
    return tuple(_vector3(c) for c in corners)


def _names(text: str) -> tuple[str, ...]:
    return tuple(part.strip() for part in text.split(",") if part.strip())


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface (every option with its unit and default)."""
    p = argparse.ArgumentParser(
        prog="gpcbf-eval",
        description=DESCRIPTION,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    scene = p.add_argument_group(
        "scene", "the task, the arm, the obstacles and the arm's constraints"
    )
    error = p.add_argument_group(
        "model error", "what the controller's model gets wrong (and the true plant's extras)"
    )
    run = p.add_argument_group("run", "seeds, episodes and the controllers compared")
    safety = p.add_argument_group("filter", "the GP-HOCBF filter (FilterConfig)")
    gp = p.add_argument_group(
        "GP", "the learned model: data, fit and posterior, or a saved model file"
    )
    output = p.add_argument_group("output", "where the results go")
    scene.add_argument(
        "--env",
        default="gpcbf_gym/UR3ObstacleTrack-v0",
        choices=sorted(gpcbf_gym.ENV_IDS),
        help="the scenario's environment",
    )
    scene.add_argument(
        "--scenario",
        type=Path,
        default=None,
        metavar="PATH",
        help="a scenario file (one JSON object: task, model errors, payload, noise, obstacle, "
        "seed, episodes; see gpcbf_gym/scenarios.py); options given here override its fields",
    )
    scene.add_argument(
        "--obstacle-center",
        type=_vector3,
        default=None,
        metavar="X,Y,Z",
        help="obstacle centre in the base frame, m (None: the task's; Reach draws its own)",
    )
    scene.add_argument(
        "--obstacle-radius",
        type=float,
        default=None,
        metavar="R",
        help="obstacle radius, m (None: the task's)",
    )
    scene.add_argument(
        "--robot",
        default="ur3",
        choices=sorted(ROBOTS),
        help="the arm (gpcbf_gym.robot.ROBOTS; its default scene, limits and control points)",
    )
    scene.add_argument(
        "--obstacles",
        type=_obstacles,
        default=None,
        metavar="X,Y,Z,R;...|JSON",
        help="1 to 8 spheres (m), ';' between them, instead of --obstacle-center/--obstacle-radius"
        '; or a JSON list of up to 16 entries, shapes as {"type": "plane"|"box"|'
        '"capsule", ...} (gpcbf_gym/shapes.py)',
    )
    scene.add_argument(
        "--joint-limits",
        type=_joint_limits,
        nargs="?",
        const=True,
        default=False,
        metavar="LOW,HIGH;...",
        help="joint position limits as barrier rows: the arm's (no value) or one LOW,HIGH "
        "(rad) per joint",
    )
    scene.add_argument(
        "--workspace",
        type=_workspace,
        default=None,
        metavar="X,Y,Z;X,Y,Z",
        help="a world box (low corner; high corner, m) the tool stays inside",
    )
    scene.add_argument(
        "--self-collision",
        action="store_true",
        help="keep the control points on non-neighbouring links apart",
    )
    scene.add_argument(
        "--backend",
        choices=BACKENDS,
        default="pybullet",
        help="the simulator (the true plant): PyBullet or MuJoCo",
    )
    scene.add_argument(
        "--obstacle-count",
        type=int,
        default=1,
        help="Reach: spheres drawn per episode (1-8: one on the way, the others flanking it)",
    )
    scene.add_argument(
        "--control-points",
        type=_names,
        default=None,
        metavar="NAME,...",
        help="points on the arm kept out of every obstacle (the arm's RobotSpec.control_points; "
        "the UR3's: tool, wrist, forearm, elbow, upper_arm; None: the tool alone)",
    )
    error.add_argument(
        "--mass-scale",
        type=float,
        default=0.8,
        help="nominal model's inertia / true inertia (the controller's model error)",
    )
    error.add_argument(
        "--coriolis-scale", type=float, default=0.9, help="nominal model's Coriolis scale"
    )
    error.add_argument(
        "--gravity-scale",
        type=float,
        default=0.0,
        help="fraction of gravity the nominal model knows (0: gravity unknown)",
    )
    error.add_argument(
        "--payload",
        type=float,
        default=0.0,
        metavar="KG",
        help="unknown payload at the tool, kg (true plant only)",
    )
    error.add_argument(
        "--plant",
        type=json_object,
        default=None,
        metavar="JSON",
        help='what the true plant adds, unknown to the model: {"joint_damping": Nm s/rad, '
        '"coulomb_friction": Nm, "armature": kg m^2 (MuJoCo), "actuator_lag_s": s}, each '
        "one value or one per joint (gpcbf_gym/envs/plant.py)",
    )
    error.add_argument(
        "--sensing",
        type=json_object,
        default=None,
        metavar="JSON",
        help='what the controllers see: {"encoder_counts_per_rev": n, "velocity": "true" | '
        '"difference", "velocity_filter": alpha, "latency_steps": k}',
    )
    error.add_argument("--noise", type=float, default=0.0, help="acceleration noise std, rad/s^2")
    run.add_argument("--seed", type=int, default=0, help="seeds the data collection and GP fit")
    run.add_argument("--episodes", type=int, default=1, help="evaluation episodes, seeds S..S+n-1")
    run.add_argument(
        "--episode-seed", type=int, default=0, help="S: the first evaluation episode's seed"
    )
    run.add_argument(
        "--controllers",
        default="pid,nominal,gp,oracle",
        help="comma-separated: pid (unfiltered baseline), nominal, gp, oracle (filters)",
    )
    output.add_argument(
        "--out", type=Path, default=Path("results"), help="folder for the table, figures, model"
    )
    run.add_argument("--smoke", action="store_true", help="short horizon and a small GP (for CI)")
    gp.add_argument(
        "--uncertainty",
        type=Path,
        default=None,
        help="reuse a saved GP model file (uncertainty.npz) instead of collecting and fitting",
    )
    safety.add_argument(
        "--k-delta",
        type=float,
        default=2.0,
        help="standard deviations in the GP bounds (the paper's k_delta)",
    )
    safety.add_argument(
        "--cost", choices=COST_METRICS, default=FilterConfig().cost, help="the filter's cost metric"
    )
    gp.add_argument(
        "--n-train",
        type=int,
        default=GPFitConfig().n_max,
        help="at most this many training points in the GP posterior",
    )
    gp.add_argument(
        "--gp-model",
        choices=GP_MODELS,
        default="affine",
        help="affine: one GP with the affine compound kernel (the exact input-gain "
        "posterior); interval: the paper's drift and total GPs with query torques",
    )
    gp.add_argument(
        "--collect-episodes",
        type=int,
        default=None,
        help="baseline episodes whose model error the GP learns (None: 2 on Track, whose "
        "episodes repeat one path; 6 on Reach, whose goals are drawn per episode, so that the "
        "data cover the goals the evaluation draws)",
    )
    gp.add_argument(
        "--calibration-episodes",
        type=int,
        default=0,
        help="affine GP: held-out baseline episodes (visited states, excited torques) on "
        "which the fitted variances are calibrated by split conformal prediction, so that "
        "k_delta sigma covers 95 %% of such queries (0: no calibration)",
    )
    safety.add_argument(
        "--no-sampled-data",
        action="store_true",
        help="use the paper's continuous-time obstacle row instead of the sampled-data row "
        "(b, bd at the end of the torque hold; see gpcbf_gym/safety/hocbf.py)",
    )
    safety.add_argument(
        "--infeasible-action",
        choices=INFEASIBLE_ACTIONS,
        default=FilterConfig().infeasible_action,
        help="what the filter applies when its rows are proven infeasible: the relaxed QP's "
        "answer or the torque that maximises the worst row",
    )
    safety.add_argument(
        "--online-window",
        type=int,
        default=FilterConfig().online_window,
        help="affine GP: condition the posterior on the closed loop's last this many samples "
        "(measured accelerations, exact GP conditioning); 0: the fitted posterior alone",
    )
    safety.add_argument(
        "--screen",
        action=argparse.BooleanOptionalAction,
        default=FilterConfig().screen,
        help="the filter's screen: check the nominal torque first against sound looser rows "
        "(the posterior only where it does not pass; reports then the screen's); "
        "--no-screen: the posterior's report on every step",
    )
    gp.add_argument(
        "--gain-kernel",
        choices=GAIN_KERNELS,
        default=AffineGPFitConfig().gain_kernel,
        help="affine GP: the input-gain kernels see the state [q, qd] or the pose q alone "
        "(Dm depends on q only)",
    )
    gp.add_argument(
        "--posterior",
        choices=POSTERIORS,
        default=None,
        help="affine GP: the exact posterior or the anchored one (exact mean, covariance never "
        "below the exact, O(N r) per step; gpcbf_gym.learning.anchored); default: the model's "
        "own (exact for a fit, a loaded file's tag)",
    )
    output.add_argument(
        "--timings",
        choices=("inline", "separate"),
        default="inline",
        help="where wall-clock values go: in results.json/csv/md, or only in timings.json "
        "(so that the results of a seeded run are the same files every time: make figures)",
    )
    run.add_argument(
        "--iterations",
        type=int,
        default=0,
        help="rounds of Algorithm 1 iterated: collect --collect-episodes episodes behind the "
        "current gp filter, merge, refit (0: the baseline's data only)",
    )
    return p


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line, a ``--scenario`` file's fields first so that explicit options win.

    Raises:
        ValueError, FileNotFoundError: an unreadable or invalid scenario file.
    """
    words = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(words)
    if args.scenario is not None:
        args = parser.parse_args([*scenario_options(read_scenario(args.scenario)), *words])
    return args


def config_from_argv(argv: Sequence[str]) -> EvalConfig:
    """The :class:`~gpcbf_gym.eval_config.EvalConfig` of a ``gpcbf-eval`` command line (a
    ``--scenario`` file's fields first); :meth:`EvalConfig.to_argv` is its inverse.

    Raises:
        ValueError, FileNotFoundError: a bad value or an unreadable scenario file.
    """
    return EvalConfig.from_namespace(parse_args(argv))
