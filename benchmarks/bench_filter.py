"""Per-step cost of the GP-HOCBF filter: reference path vs fast path, same states, same GPs.

For each training-set size N it fits the two GPs on Track data (collected with the PID baseline,
every step, excited), then times ``GPHOCBFFilter.filter`` on the same seeded states near the
obstacle for

* the reference path: GPyTorch prediction (exact settings) + the cvxpy formulation;
* the fast path: the cached exact posterior + DAQP on the epigraph form, for the paper's
  interval model (two GPs, query torques) and, for N in ``--affine-sizes``, for the affine-kernel
  GP (the default model: one GP, the exact input-gain posterior; hyperparameters fitted on at
  most 200 of the N points), with and without the online window (``--online-windows``: the
posterior also conditioned on the last samples given to ``observe``, whose time is included),

broken down into model terms (kinematics, nominal dynamics), GP posterior, bound and row
assembly, and QP solve (median, 90th percentile and mean after warm-up). Also: PyBullet env
steps per second with and without the wrapper, GP fitting time for each N, and the planner's
time per Track horizon. Prints markdown tables and writes JSON.

The affine rows are timed for each posterior of ``--posteriors``: ``exact`` (the cached
``L^-1``) and ``anchored`` (``gpcbf_gym.learning.anchored``: exact mean, Galerkin covariance on
recent anchor states; ``anchored-lag`` computes new anchors in a worker thread). The anchored
posterior follows the states it is asked about, so every affine row is timed on the same
closed-loop **sequence** of states (a held-out Track episode in order, shifted off the data),
not on shuffled ones. Its **soundness** (``--soundness-states``, at every affine N): the minimum
over states near the data (held-out episodes in order) and far from it (smooth walks 1 rad and
3 rad/s away) of ``sigma_anchored / sigma_exact`` for ``Delta(x, u)`` and ``Da`` (>= 1 up to
rounding by construction), and the 2-sigma coverage of the true ``Da`` and ``Delta`` on the near
states for both posteriors. Every affine GP is first calibrated (``--calibration-episodes``,
:mod:`gpcbf_gym.learning.calibration`: split conformal on a held-out Track episode, its variance
factors printed) and timed as calibrated; the coverage before calibration is reported beside.
With the screen the rows say which step of its walk let the steps through (levels 0 / 1 / 2,
and the share with the mean bounded from a nearby state's: ``AffineGP.screening_walk``).

    python benchmarks/bench_filter.py                 # make bench
    python benchmarks/bench_filter.py --smoke         # seconds, for a quick check
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from gpcbf_gym.agents import CBFVelocityPlanner, PlannerPIDPolicy
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.learning import (
    CALIBRATION_EXCITATION,
    POSTERIORS,
    AffineGPFitConfig,
    AffineGPUncertainty,
    AnchoredConfig,
    GPFitConfig,
    calibrate_affine,
    collect,
    fit_affine_uncertainty,
    fit_uncertainty,
)
from gpcbf_gym.robot import TORQUE_LIMITS, model_uncertainty_along
from gpcbf_gym.rollout import rollout
from gpcbf_gym.safety import FilterConfig, GPHOCBFFilter
from gpcbf_gym.wrappers import SafetyFilter

PARTS = ("model_s", "uncertainty_s", "assembly_s", "qp_s")


def _states(env: ArmObstacleEnv, n: int, seed: int) -> tuple[np.ndarray, ...]:
    """``n`` seeded states near the Track obstacle, torques, and accelerations to observe
    (the trajectory's own, at the unperturbed states: only their cost matters here)."""
    trajectory = rollout(env, PlannerPIDPolicy.from_env(env))
    rng = np.random.default_rng(seed)
    picks = rng.choice(np.arange(500, 1500), n)
    states = trajectory.x[picks] + rng.normal(0, 1, (n, 12)) * np.r_[[0.03] * 6, [0.3] * 6]
    torques = trajectory.u_nominal[picks] + rng.normal(0, 0.2, (n, 6)) * TORQUE_LIMITS
    qdd = (trajectory.x[picks, 6:] - trajectory.x[picks - 1, 6:]) / env.control_dt
    return states, np.clip(torques, -TORQUE_LIMITS, TORQUE_LIMITS), qdd


def _time_filter(
    flt: GPHOCBFFilter,
    states: np.ndarray,
    torques: np.ndarray,
    warmup: int = 20,
    accelerations: np.ndarray | None = None,
) -> dict[str, Any]:
    """Median and p90 of the filter call and its parts; with ``accelerations`` (n, 6) every call
    is followed by :meth:`GPHOCBFFilter.observe` (the online window; its time is added to the
    step's and reported as ``observe``), the window filled during the warm-up."""
    observe = accelerations is not None and flt.learns_online
    for k, (x, u) in enumerate(zip(states[:warmup], torques[:warmup], strict=True)):
        u_safe, _ = flt.filter(x, u)
        if observe:
            flt.observe(x, u_safe, accelerations[k])  # type: ignore[index]
    totals: list[float] = []
    parts: dict[str, list[float]] = {p: [] for p in (*PARTS, "observe_s")}
    active = screened = bounded = 0
    levels: dict[int, int] = {}
    by_step: dict[str, list[float]] = {}  # the step times by what the screen did
    for k, (x, u) in enumerate(zip(states[warmup:], torques[warmup:], strict=True)):
        u_safe, report = flt.filter(x, u)
        start = time.perf_counter()
        if observe:
            flt.observe(x, u_safe, accelerations[warmup + k])  # type: ignore[index]
        parts["observe_s"].append(time.perf_counter() - start)
        totals.append(report.solve_time_s + parts["observe_s"][-1])
        for p in PARTS:
            parts[p].append(report.timings[p])
        active += report.solver_status != "inactive"
        screened += report.screened
        bounded += bool(report.screen_bounded_mean)
        if report.screen_level is not None:
            levels[report.screen_level] = levels.get(report.screen_level, 0) + 1
        walk = (
            f"level {report.screen_level}{', bounded' if report.screen_bounded_mean else ''}"
            if report.screened
            else "not screened"
        )
        by_step.setdefault(walk, []).append(totals[-1])
    ms = lambda v: 1e3 * np.asarray(v)  # noqa: E731
    return {
        "steps": len(totals),
        "active_fraction": active / len(totals),
        "screened_fraction": screened / len(totals),
        "bounded_mean_fraction": bounded / len(totals),
        "screen_level_fractions": [
            levels.get(level, 0) / len(totals) for level in range(max(levels, default=-1) + 1)
        ],
        "total_ms_median": float(np.median(ms(totals))),
        "total_ms_p90": float(np.percentile(ms(totals), 90)),
        "total_ms_mean": float(np.mean(ms(totals))),
        "step_ms_median_by_screen": {
            walk: float(np.median(ms(times))) for walk, times in sorted(by_step.items())
        },
        **{f"{p[:-2]}_ms_median": float(np.median(ms(parts[p]))) for p in parts},
        **{f"{p[:-2]}_ms_p90": float(np.percentile(ms(parts[p]), 90)) for p in parts},
    }


def _levels(row: dict[str, Any]) -> str:
    """`` (a / b / c; d bounded)``: the shares of the steps each screening level let through
    (0 the prior's covariance, 1 the subset's, 2 a nearby state's subset covariance widened),
    and of those with the mean bounded from a nearby state's, if any."""
    shares = row.get("screen_level_fractions") or []
    if not shares:
        return ""
    bounded = row.get("bounded_mean_fraction", 0.0)
    return f" ({' / '.join(f'{v:.2f}' for v in shares)}; {bounded:.2f} bounded)"


def _sequence(env: ArmObstacleEnv, n: int, seed: int) -> tuple[np.ndarray, ...]:
    """``n`` states of held-out Track episodes **in order** (each shifted by one random offset
    of 0.02 rad, 0.1 rad/s), torques perturbed as in :func:`_states`, and the accelerations."""
    rng = np.random.default_rng(seed)
    parts: list[list[np.ndarray]] = [[], [], []]
    episode = 0
    while sum(len(x) for x in parts[0]) < n:
        env.reset(seed=seed + episode)
        trajectory = rollout(env, PlannerPIDPolicy.from_env(env))
        x = trajectory.x[1:] + rng.normal(0, 1, 12) * np.r_[[0.02] * 6, [0.1] * 6]
        u = trajectory.u_nominal[1:] + rng.normal(0, 0.2, (len(x), 6)) * TORQUE_LIMITS
        qdd = np.diff(trajectory.x[:, 6:], axis=0) / env.control_dt
        for part, value in zip(
            parts, (x, np.clip(u, -TORQUE_LIMITS, TORQUE_LIMITS), qdd), strict=True
        ):
            part.append(value)
        episode += 1
    return tuple(np.concatenate(part)[:n] for part in parts)


def _soundness(
    env: ArmObstacleEnv,
    exact: AffineGPUncertainty,
    config: AnchoredConfig,
    n: int,
    seed: int,
    fitted: AffineGPUncertainty | None = None,
) -> dict[str, float]:
    """Soundness and coverage of the anchored posterior against the exact one (module
    docstring): ``n / 2`` states near the data, ``n / 2`` far, in sequences of 500 with the
    anchors forgotten between them (as a filter does at a reset). With ``fitted`` (the model
    before calibration) also its exact posterior's coverage (``coverage_*_fitted``)."""
    fast = AffineGPUncertainty(exact.gp, exact.k_delta, approximation=config)
    near_x, near_u, _ = _sequence(env, n - n // 2, seed)
    rng = np.random.default_rng(seed)
    far_x, far_u = [], []
    for start in range(0, n // 2, 500):
        length = min(500, n // 2 - start)
        walk = np.cumsum(rng.normal(0.0, 0.005, (length, 12)), axis=0)
        offset = rng.choice([-1.0, 1.0], 12) * np.r_[[1.0] * 6, [3.0] * 6]
        far_x.append(near_x[start % len(near_x)] + offset + walk)
        far_u.append(
            np.clip(rng.normal(0, 0.2, (length, 6)) * TORQUE_LIMITS, -TORQUE_LIMITS, TORQUE_LIMITS)
        )
    sequences = [
        (near_x[k : k + 500], near_u[k : k + 500], True) for k in range(0, len(near_x), 500)
    ] + [(x, u, False) for x, u in zip(far_x, far_u, strict=True)]
    ratio_delta: list[np.ndarray] = []
    ratio_da: list[np.ndarray] = []
    covered: dict[str, dict[str, list[np.ndarray]]] = {
        p: {"da": [], "delta": []} for p in POSTERIORS
    }
    if fitted is not None:
        covered["fitted"] = {"da": [], "delta": []}
    for X, U, near in tqdm(sequences, desc="soundness", leave=False):
        fast.forget()
        out = {"exact": exact.predict_error(X, U), "anchored": fast.predict_error(X, U)}
        ratio_da.append(out["anchored"][1] / out["exact"][1])
        ratio_delta.append(out["anchored"][3] / out["exact"][3])
        if near and fitted is not None:
            out["fitted"] = fitted.predict_error(X, U)
        if near:
            truth_da, truth_delta = model_uncertainty_along(env.true_model, env.nominal_model, X, U)
            for name, (mu_a, sd_a, mu, sd) in out.items():
                covered[name]["da"].append(np.abs(truth_da - mu_a) <= 2 * sd_a)
                covered[name]["delta"].append(np.abs(truth_delta - mu) <= 2 * sd)
    rd, ra = np.concatenate(ratio_delta), np.concatenate(ratio_da)
    return {
        "states": n,
        "ratio_delta_min": float(rd.min()),
        "ratio_delta_median": float(np.median(rd)),
        "ratio_delta_p90": float(np.percentile(rd, 90)),
        "ratio_da_min": float(ra.min()),
        **{
            f"coverage_{kind}_{name}": float(np.mean(np.concatenate(covered[name][kind])))
            for name in covered
            for kind in ("da", "delta")
        },
    }


def _steps_per_second(env: Any, steps: int, seed: int = 0) -> float:
    env.reset(seed=seed)
    env.action_space.seed(seed)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(0.2 * env.action_space.sample())
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="200,500,1000,2000")
    parser.add_argument("--steps", type=int, default=1000, help="timed filter steps per path")
    parser.add_argument(
        "--reference-steps-large",
        type=int,
        default=100,
        help="timed reference-path steps for N > 500 (GPyTorch refactorises "
        "K at every call there: about 0.3 s per step at N = 1000)",
    )
    parser.add_argument(
        "--fit-iterations",
        type=int,
        default=20,
        help="Adam steps for the timed fits (the defaults use 150)",
    )
    parser.add_argument(
        "--affine-sizes",
        default="200,400,1000,2000,4000",
        help="N for the affine-GP fast path rows",
    )
    parser.add_argument(
        "--posteriors",
        default="exact,anchored,anchored-lag",
        help="affine rows: the posteriors to time (exact; anchored: AnchoredConfig(); "
        "anchored-lag: AnchoredConfig(lag=5), new anchors in a worker thread)",
    )
    parser.add_argument(
        "--exact-steps-large",
        type=int,
        default=100,
        help="timed exact-posterior steps for affine N > 1000 (26 ms per step at N = 2000)",
    )
    parser.add_argument(
        "--soundness-states",
        type=int,
        default=10_000,
        help="states of the soundness column at N <= 1000 (a fifth of them above: the exact "
        "posterior they are compared with costs O(N^2) each)",
    )
    parser.add_argument(
        "--bound-centres",
        default="nominal",
        help="affine rows: FilterConfig.bound_centre values to time (nominal: the default "
        "inner approximations of the cone; origin: the triangle inequality at zero)",
    )
    parser.add_argument(
        "--online-windows",
        default="0,25",
        help="affine rows: FilterConfig.online_window values to time (0: the fitted posterior "
        "alone; 25, the default: conditioned on the last 25 observed samples, observe() "
        "included in the step)",
    )
    parser.add_argument(
        "--screens",
        default="off,on",
        help="affine rows: FilterConfig.screen values to time (on: the nominal torque is first "
        "checked against the screening posterior's rows, gpcbf-train's default)",
    )
    parser.add_argument(
        "--calibration-episodes",
        type=int,
        default=1,
        help="affine rows: held-out Track episodes (CALIBRATION_EXCITATION, every 3rd step) "
        "the fitted variances are calibrated on (split conformal, 95 %% for k = 2) before "
        "anything is timed; 0: the fitted model as it is",
    )
    parser.add_argument(
        "--smoke", action="store_true", help="N=200, 60 steps, 200 soundness states"
    )
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/bench_filter.json"))
    args = parser.parse_args()
    sizes = [200] if args.smoke else [int(s) for s in args.sizes.split(",")]
    affine_sizes = [200] if args.smoke else [int(s) for s in args.affine_sizes.split(",") if s]
    steps = 60 if args.smoke else args.steps

    env = ArmObstacleEnv(task="track")
    policy = PlannerPIDPolicy.from_env(env)
    largest = max(sizes + affine_sizes)
    data = collect(env, policy, episodes=1 + largest // 1500, stride=1, seed=0)
    longest = max([int(w) for w in args.online_windows.split(",") if w] or [0])
    states, torques, _ = _states(env, steps + 20 + 2 * longest, seed=1)
    rows, models = [], {}
    for n in tqdm(sizes, desc="N"):
        start = time.perf_counter()
        model = fit_uncertainty(data, GPFitConfig(n_max=n, iterations=args.fit_iterations))
        fit_s = time.perf_counter() - start
        models[n] = model
        paths = {
            "reference": (replace(model, reference=True), FilterConfig(qp_solver="cvxpy")),
            "fast": (model, FilterConfig()),
        }
        timed = {
            "reference": steps if n <= 500 else min(steps, args.reference_steps_large),
            "fast": steps,
        }
        timings = {}
        for name, (unc, cfg) in paths.items():
            warmup = 5 if timed[name] < steps else 20
            flt = GPHOCBFFilter(env.nominal_model, [env.obstacle], unc, cfg)
            count = warmup + timed[name]
            timings[name] = _time_filter(flt, states[:count], torques[:count], warmup)
        rows.append(
            {
                "N": n,
                "fit_s": fit_s,
                "fit_iterations": args.fit_iterations,
                **{
                    f"{path}_{key}": value
                    for path, t in timings.items()
                    for key, value in t.items()
                },
            }
        )

    affine_rows, soundness = [], {}
    posteriors = {
        "exact": None,
        "anchored": AnchoredConfig(),
        "anchored-lag": AnchoredConfig(lag=5),
    }
    chosen = [p for p in args.posteriors.split(",") if p]
    unknown = set(chosen) - set(posteriors)
    if unknown:
        parser.error(f"--posteriors: unknown {sorted(unknown)}, choose from {list(posteriors)}")
    windows = [int(w) for w in args.online_windows.split(",") if w]
    screen_names = {"off": False, "on": True}
    screens = [screen_names[v] for v in args.screens.split(",") if v]
    sequence = _sequence(env, steps + 20 + 2 * max(windows or [0]), seed=500)
    held_out = (
        collect(
            env,
            policy,
            episodes=args.calibration_episodes,
            excitation=CALIBRATION_EXCITATION,
            stride=25 if args.smoke else 3,
            seed=900,
        )
        if args.calibration_episodes > 0
        else None
    )
    calibrations: dict[int, dict[str, Any]] = {}
    for n in tqdm(affine_sizes, desc="N (affine)"):
        start = time.perf_counter()
        fit = AffineGPFitConfig(n_max=n, iterations=args.fit_iterations)
        fitted = fit_affine_uncertainty(data, fit)
        fit_s = time.perf_counter() - start
        affine = fitted
        if held_out is not None:
            start = time.perf_counter()
            affine, calibration = calibrate_affine(fitted, held_out)
            calibrations[n] = {**calibration.as_dict(), "time_s": time.perf_counter() - start}
        for name in chosen:
            source = AffineGPUncertainty(affine.gp, approximation=posteriors[name])
            timed_steps = steps if name != "exact" or n <= 1000 else args.exact_steps_large
            for centre, window, screen in itertools.product(
                args.bound_centres.split(","), windows, screens
            ):
                config = FilterConfig(bound_centre=centre, online_window=window, screen=screen)
                flt = GPHOCBFFilter(
                    env.nominal_model, [env.obstacle], source, config, control_dt=env.control_dt
                )
                warmup = 20 + 2 * window  # the window fills during the warm-up
                count = timed_steps + warmup
                timed = _time_filter(
                    flt,
                    sequence[0][:count],
                    sequence[1][:count],
                    warmup,
                    sequence[2][:count],
                )
                affine_rows.append(
                    {
                        "N": affine.gp.n_train,
                        "posterior": name,
                        "bound_centre": centre,
                        "online_window": window,
                        "screen": screen,
                        "fit_s": fit_s,
                        "fit_iterations": args.fit_iterations,
                        "calibrated": held_out is not None,
                        "refreshes": getattr(
                            getattr(flt.uncertainty, "model", None), "refreshes", None
                        ),
                        **timed,
                    }
                )
        if "anchored" in chosen:
            states = args.soundness_states if n <= 1000 else args.soundness_states // 5
            anchored = posteriors["anchored"]
            assert anchored is not None
            soundness[n] = _soundness(
                env,
                affine,
                anchored,
                200 if args.smoke else states,
                seed=700,
                fitted=fitted if held_out is not None else None,
            )

    model_500 = models.get(500, models[sizes[0]])
    raw = ArmObstacleEnv(task="track")
    wrapped = SafetyFilter(ArmObstacleEnv(task="track"), "gp", model_500)
    env_rates = {
        "env_steps_per_s": _steps_per_second(raw, 200 if args.smoke else 3000),
        "filtered_env_steps_per_s": _steps_per_second(wrapped, 100 if args.smoke else 1000),
        "filtered_env_N": 500 if 500 in models else sizes[0],
    }
    planner = CBFVelocityPlanner(env.nominal_model.robot, [env.obstacle])
    plan_times = []
    for _ in range(1 if args.smoke else 3):
        start = time.perf_counter()
        planner.plan(env.task.q0, env.task.target, env.task.duration_s, env.control_dt)
        plan_times.append(time.perf_counter() - start)

    print(
        f"\nmachine: {os.cpu_count()} cores, {platform.processor() or platform.machine()}, "
        f"python {platform.python_version()}; {steps} timed steps per path"
    )
    print(
        "\n| N | path | timed steps | step median (ms) | step p90 (ms) | model (ms) | "
        "GP posterior (ms) | assembly (ms) | QP (ms) | QP active | speed-up (median) | fit (s) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        speedup = r["reference_total_ms_median"] / r["fast_total_ms_median"]
        for path in ("reference", "fast"):
            v = {
                key[len(path) + 1 :]: value
                for key, value in r.items()
                if key.startswith(path + "_")
            }
            ratio = f"{speedup:.1f}x" if path == "fast" else ""
            print(
                f"| {r['N']} | {path} | {v['steps']} | {v['total_ms_median']:.3f} | "
                f"{v['total_ms_p90']:.3f} | {v['model_ms_median']:.3f} | "
                f"{v['uncertainty_ms_median']:.3f} | {v['assembly_ms_median']:.3f} | "
                f"{v['qp_ms_median']:.3f} | {v['active_fraction']:.2f} | {ratio} | "
                f"{r['fit_s']:.1f} ({r['fit_iterations']} it) |"
            )
    reference = {r["N"]: r["reference_total_ms_median"] for r in rows}
    print(
        "\nAffine GP (the default model), the same closed-loop sequence of states for every "
        "row:\n\n| N | posterior | centre, window, screen | timed steps | step median (ms) | "
        "p90 (ms) | mean (ms) | model (ms) | GP posterior (ms) | assembly (ms) | QP (ms) | "
        "QP active | screened (by level) | vs reference (median) | fit (s) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in affine_rows:
        ratio = f"{reference[r['N']] / r['total_ms_median']:.0f}x" if r["N"] in reference else "-"
        print(
            f"| {r['N']} | {r['posterior']} | {r['bound_centre']}, {r['online_window']}, "
            f"{'on' if r['screen'] else 'off'} | "
            f"{r['steps']} | {r['total_ms_median']:.3f} | {r['total_ms_p90']:.3f} | "
            f"{r['total_ms_mean']:.3f} | {r['model_ms_median']:.3f} | "
            f"{r['uncertainty_ms_median'] + r['observe_ms_median']:.3f} | "
            f"{r['assembly_ms_median']:.3f} | "
            f"{r['qp_ms_median']:.3f} | {r['active_fraction']:.2f} | "
            f"{r['screened_fraction']:.2f}{_levels(r)} | {ratio or ''} | "
            f"{r['fit_s']:.1f} ({r['fit_iterations']} it) |"
        )
    screened_rows = [r for r in affine_rows if r["screen"]]
    if screened_rows:
        print("\nStep median (ms) by what the screen did, screened rows:\n")
        for r in screened_rows:
            counts = r["step_ms_median_by_screen"]
            parts = ", ".join(f"{walk} {ms:.3f}" for walk, ms in counts.items())
            print(f"- N = {r['N']}, {r['posterior']}, window {r['online_window']}: {parts}")
    if calibrations:
        print(
            "\nCalibration (split conformal on one held-out Track episode, the visited states "
            "under excited torques; variance factors per output, the larger of Da's and "
            "Delta's):\n\n| N | samples (Da, Delta) | scale (joints 1-6) | held-out Delta in "
            "±2σ before (min over joints) | time (s) |"
        )
        print("|---|---|---|---|---|")
        for n, c in calibrations.items():
            print(
                f"| {n} | {c['samples'][0]}, {c['samples'][1]} | "
                f"{' / '.join(f'{v:.2f}' for v in c['scale'])} | "
                f"{min(c['covered_before_delta']):.3f} | {c['time_s']:.1f} |"
            )
    if soundness:
        print(
            "\nSoundness of the anchored posterior (sigma_anchored / sigma_exact, >= 1 up to "
            "rounding) and 2-sigma coverage of the true Da and Delta on held-out states near "
            "the data:\n\n| N | states | min (Delta) | min (Da) | median (Delta) | p90 (Delta) "
            "| coverage Da exact | Da anchored | Delta exact | Delta anchored | Da, Delta "
            "before calibration (exact) |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        for n, v in soundness.items():
            before = (
                f"{v['coverage_da_fitted']:.3f}, {v['coverage_delta_fitted']:.3f}"
                if "coverage_da_fitted" in v
                else "-"
            )
            print(
                f"| {n} | {v['states']} | {v['ratio_delta_min']:.6f} | {v['ratio_da_min']:.6f} "
                f"| {v['ratio_delta_median']:.4f} | {v['ratio_delta_p90']:.3f} | "
                f"{v['coverage_da_exact']:.3f} | {v['coverage_da_anchored']:.3f} | "
                f"{v['coverage_delta_exact']:.3f} | {v['coverage_delta_anchored']:.3f} | "
                f"{before} |"
            )
    print(
        f"\nenv steps/s: {env_rates['env_steps_per_s']:.0f} without the filter, "
        f"{env_rates['filtered_env_steps_per_s']:.0f} with the gp filter "
        f"(N = {env_rates['filtered_env_N']}); planner: {np.median(plan_times):.2f} s per "
        f"Track horizon (1500 steps)"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            {
                "rows": rows,
                "affine_rows": affine_rows,
                "soundness": {str(n): v for n, v in soundness.items()},
                "calibration": {str(n): v for n, v in calibrations.items()},
                **env_rates,
                "planner_s_median": float(np.median(plan_times)),
                "steps": steps,
                "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
