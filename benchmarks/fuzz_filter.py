"""Fuzz the filter core: does its report ever lie, does it ever crash or pass a torque silently?

For each uncertainty mode (``gp``, ``nominal``, ``oracle``) it draws seeded cases on the Track
scenario and calls :meth:`GPHOCBFFilter.filter` on the fast path (cached posterior + DAQP) and
the reference path (GPyTorch + cvxpy):

* states **near** the obstacle (the baseline's path, perturbed by 0.03 rad / 0.3 rad/s),
  **wide** (0.3 rad / 2 rad/s) and **far** (uniform in the joint limits, up to 5 rad/s);
* nominal torques **in** the box, **out** of it (1-10x the limits), **extreme** (1e3-1e9 Nm)
  and zero; the full torque box or a tight one (0.05x, often infeasible); with and without the
  UR3's joint-speed rows (13 rows instead of 1);
* **non-finite** states or torques (NaN, +-inf), which must raise ``ValueError``.

Defect counts (every one must be 0):

* ``crash``: an exception other than the documented ``ValueError`` for non-finite input, or no
  error for it;
* ``nan``: a non-finite torque; ``outside_box``: a torque outside the box;
* ``false_relaxed``: ``relaxed`` or ``fallback`` although some torque in the box meets every row,
  judged independently of the filter's certificate (one row: the exact box maximum
  ``c + sum_j max(|g_j| - rho_j, 0) u_max_j``; several: the max-min LP solved by Clarabel);
* ``feasible_lie``: ``feasible`` disagrees with the rows evaluated at the applied torque;
* ``silent``: ``intervened`` disagrees with whether the torque differs from ``u_nom``, or
  ``u_nom`` passed as ``inactive`` although it is outside the box or violates a row (a relaxed
  answer equal to ``u_nom``, reported ``feasible=False``, is not silent);
* ``mismatch``: fast and reference disagree on feasibility, or by more than 1e-6 Nm on a
  feasible case (for ``gp-affine``, whose fast path picks among inner approximations of the
  exact cone by the solvers' answers, so that the two backends may stop at different points of
  it: costs more than 1 % apart). ``feasible`` is judged on the exact cone for ``gp-affine``.

    python benchmarks/fuzz_filter.py            # make fuzz: 10,000 cases per mode
    python benchmarks/fuzz_filter.py --smoke    # 200 per mode, seconds
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path
from typing import Any

import cvxpy as cp
import numpy as np
from tqdm.auto import tqdm

from gpcbf_gym.agents import PlannerPIDPolicy
from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.learning import (
    AffineGPFitConfig,
    AffineGPUncertainty,
    AnchoredConfig,
    GPFitConfig,
    NominalUncertainty,
    OracleUncertainty,
    collect,
    fit_affine_uncertainty,
    fit_uncertainty,
)
from gpcbf_gym.learning.uncertainty import UncertaintySource
from gpcbf_gym.robot import POSITION_LIMITS, TORQUE_LIMITS, VELOCITY_LIMITS
from gpcbf_gym.rollout import rollout
from gpcbf_gym.safety import FilterConfig, GPHOCBFFilter, HOCBFRows

DEFECTS = ("crash", "nan", "outside_box", "false_relaxed", "feasible_lie", "silent", "mismatch")
MODES = ("gp", "gp-affine", "gp-anchored", "nominal", "oracle")
"""``gp``: the interval model; ``gp-affine``: the default model (affine kernel, the cone's
inner approximations centred at the nominal torque, conditioned online: both paths observe the
same samples); ``gp-anchored``: the same with the anchored posterior (both paths' filters keep
their own anchors, from the same queries)."""
TOL = 1e-7  # FilterConfig's default row tolerance


def _filters(
    env: ArmObstacleEnv, source: UncertaintySource, reference: UncertaintySource
) -> dict[tuple[float, bool], tuple[GPHOCBFFilter, GPHOCBFFilter]]:
    """(fast, reference) per (box scale, joint-speed rows)."""
    out = {}
    for box in (1.0, 0.05):
        for speed in (False, True):
            kwargs: dict[str, Any] = {"torque_limits": tuple(box * TORQUE_LIMITS)}
            if speed:
                kwargs["joint_speed_limits"] = tuple(VELOCITY_LIMITS)
            pair = tuple(
                GPHOCBFFilter(
                    env.nominal_model,
                    [env.obstacle],
                    src,
                    FilterConfig(qp_solver=solver, **kwargs),
                    control_dt=env.control_dt,
                )
                for src, solver in ((source, "daqp"), (reference, "cvxpy"))
            )
            out[(box, speed)] = (pair[0], pair[1])
    return out


def _case(
    rng: np.random.Generator, path_x: np.ndarray, path_u: np.ndarray
) -> tuple[np.ndarray, np.ndarray, str]:
    """A state (12,), a nominal torque (6,) and the case's kind."""
    kind = rng.choice(["near", "wide", "far"])
    k = rng.integers(len(path_x))
    if kind == "far":
        x = np.concatenate([rng.uniform(-1, 1, 6) * POSITION_LIMITS, rng.uniform(-5, 5, 6)])
    else:
        spread = (0.03, 0.3) if kind == "near" else (0.3, 2.0)
        x = path_x[k] + rng.normal(0, 1, 12) * np.r_[[spread[0]] * 6, [spread[1]] * 6]
    torque = rng.choice(["in", "out", "extreme", "zero"], p=[0.5, 0.2, 0.2, 0.1])
    if torque == "in":
        u = np.clip(
            path_u[k] + rng.normal(0, 0.3, 6) * TORQUE_LIMITS, -TORQUE_LIMITS, TORQUE_LIMITS
        )
    elif torque == "out":
        u = rng.uniform(-10, 10, 6) * TORQUE_LIMITS
    elif torque == "extreme":
        u = rng.normal(size=6) * 10.0 ** rng.uniform(3, 9)
    else:
        u = np.zeros(6)
    return x, u, f"{kind}/{torque}"


def _non_finite(rng: np.random.Generator, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, ...]:
    bad = rng.choice([np.nan, np.inf, -np.inf])
    x, u = x.copy(), u.copy()
    if rng.random() < 0.5:
        x[rng.integers(12)] = bad
    else:
        u[rng.integers(6)] = bad
    return x, u


def _some_torque_meets_the_rows(rows: HOCBFRows, limits: np.ndarray) -> bool:
    """Whether a torque in the box meets every row, decided without the filter's certificate
    (see the module docstring); rows divided by their scale over the box."""
    scale = np.maximum(np.abs(rows.c), (np.abs(rows.G) + rows.rho) @ limits)
    if len(rows.c) == 1:
        gain = np.maximum(np.abs(rows.G[0]) - rows.rho[0], 0.0) @ limits
        return bool((rows.c[0] + gain) / scale[0] > 1e-12)
    v, m = cp.Variable(6), cp.Variable()
    u = cp.multiply(limits, v)
    row = cp.multiply(rows.c + rows.G @ u - rows.rho @ cp.abs(u), 1.0 / scale)
    problem = cp.Problem(cp.Maximize(m), [row >= m, cp.abs(v) <= 1])
    problem.solve(solver=cp.CLARABEL)
    return m.value is not None and float(m.value) > 1e-6  # beyond Clarabel's accuracy


def _check(
    fast: GPHOCBFFilter, ref: GPHOCBFFilter, x: np.ndarray, u_nom: np.ndarray
) -> tuple[Counter[str], str, dict[str, Any]]:
    defects: Counter[str] = Counter()
    u, report = fast.filter(x, u_nom)
    u_ref, report_ref = ref.filter(x, u_nom)
    limits = fast.limits
    rows = fast.rows(x)  # centred at zero: a torque that meets them meets every form
    # judged on the tightest bound the source has (the exact cone for the affine model: every
    # inner approximation the filter may use is below it, so a "feasible" answer must meet it)
    margin = rows.cone_margin(u)
    status = report.solver_status.split(":")[0]
    if status in ("optimal", "relaxed"):  # which backend answered: the configured one or the other
        status = ":".join(report.solver_status.split(":")[:2])
    defects["nan"] += int(not np.all(np.isfinite(u)))
    defects["outside_box"] += int(np.any(np.abs(u) > limits))
    defects["feasible_lie"] += int(report.feasible != bool(np.all(margin >= -TOL)))
    if status.startswith(("relaxed", "fallback")):
        defects["false_relaxed"] += int(_some_torque_meets_the_rows(rows, limits))
    passed = bool(np.max(np.abs(u - u_nom)) <= 1e-9)  # the report's own resolution
    nominal_ok = bool(np.all(np.abs(u_nom) <= limits) and np.all(rows.cone_margin(u_nom) >= 0.0))
    unchecked = status == "inactive" and not nominal_ok  # let through as if nothing were wrong
    defects["silent"] += int(report.intervened == passed or unchecked)
    costs: list[float] | None = None
    if getattr(fast.uncertainty, "centres", False):  # the affine model: compare costs
        W = fast._cost_weight(rows)  # the paths may pick different points of the exact cone
        cost, cost_ref = costs = [float((v - u_nom) @ W @ (v - u_nom)) for v in (u, u_ref)]
        apart = abs(cost - cost_ref) > 1e-2 * max(cost, cost_ref) + 1e-9
    else:
        apart = bool(np.max(np.abs(u - u_ref)) > 1e-6)
    if report.feasible != report_ref.feasible or (report.feasible and apart):
        defects["mismatch"] += 1
    detail = {  # what a failure record shows of both paths
        "solver_status": [report.solver_status, report_ref.solver_status],
        "feasible": [report.feasible, report_ref.feasible],
        "max_abs_du_nm": float(np.max(np.abs(u - u_ref))),
        **({"cost": costs} if costs is not None else {}),
    }
    return +defects, status, detail  # unary plus drops the zero counts


def fuzz_mode(
    filters: dict[tuple[float, bool], tuple[GPHOCBFFilter, GPHOCBFFilter]],
    path: tuple[np.ndarray, np.ndarray],
    cases: int,
    seed: int,
    label: str,
) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    defects: Counter[str] = Counter()
    statuses: Counter[str] = Counter()
    failures: list[dict[str, Any]] = []
    keys = list(filters)
    start = time.perf_counter()
    for i in tqdm(range(cases), desc=label, leave=False):
        fast, ref = filters[keys[rng.integers(len(keys))]]
        x, u_nom, kind = _case(rng, *path)
        if fast.learns_online and rng.random() < 0.5:  # a sample into both windows
            qdd = rng.normal(0.0, 5.0, 6)
            for flt in (fast, ref):
                flt.observe(x, np.clip(u_nom, -fast.limits, fast.limits), qdd)
        if rng.random() < 0.05:
            x, u_nom = _non_finite(rng, x, u_nom)
            found = Counter(crash=1)  # also when a non-finite input raises no error
            detail: dict[str, Any] = {}
            try:
                fast.filter(x, u_nom)
            except ValueError:
                found = Counter()
            except Exception:
                pass
            statuses["rejected" if not found else "crash"] += 1
        else:
            try:
                found, status, detail = _check(fast, ref, x, u_nom)
            except Exception:
                found, status, detail = Counter(crash=1), "crash", {}
            statuses[status] += 1
        defects.update(found)
        if found and len(failures) < 20:
            failures.append(
                {
                    "case": i,
                    "kind": kind,
                    "defects": dict(found),
                    "x": x.tolist(),
                    "u_nom": u_nom.tolist(),
                    **detail,
                }
            )
    return {
        "cases": cases,
        "defects": {d: defects.get(d, 0) for d in DEFECTS},
        "statuses": dict(statuses),
        "failures": failures,
        "wall_time_s": time.perf_counter() - start,
    }


def _sources(env: ArmObstacleEnv, smoke: bool) -> dict[str, tuple[Any, Any]]:
    policy = PlannerPIDPolicy.from_env(env)
    gp = fit_uncertainty(
        collect(env, policy, stride=10), GPFitConfig(n_max=150, iterations=10 if smoke else 30)
    )
    oracle = OracleUncertainty(env.true_model, env.nominal_model)
    fit = AffineGPFitConfig(n_max=150, iterations=10 if smoke else 30)
    affine = fit_affine_uncertainty(collect(env, policy, stride=10), fit)
    anchored = AffineGPUncertainty(affine.gp, approximation=AnchoredConfig())
    return {
        "gp": (gp, replace(gp, reference=True)),
        "gp-affine": (affine, affine),
        "gp-anchored": (anchored, anchored),
        "nominal": (NominalUncertainty(), NominalUncertainty()),
        "oracle": (oracle, oracle),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=10_000, help="cases per mode (default 10000)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the case draws (default 0)")
    parser.add_argument("--smoke", action="store_true", help="200 cases per mode, a small GP fit")
    parser.add_argument(
        "--modes", default=",".join(MODES), help=f"comma-separated, of {MODES} (default all)"
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("benchmarks/results/fuzz_filter.json"),
        help="JSON output (default benchmarks/results/fuzz_filter.json)",
    )
    args = parser.parse_args()
    cases = 200 if args.smoke else args.cases
    env = ArmObstacleEnv(task="track", payload_kg=0.3)
    trajectory = rollout(env, PlannerPIDPolicy.from_env(env))
    path = (trajectory.x, trajectory.u_nominal)
    results = {}
    modes = [m for m in args.modes.split(",") if m]
    unknown = sorted(set(modes) - set(MODES))
    if unknown:
        parser.error(f"unknown --modes {unknown}; known: {MODES}")
    for i, (mode, (source, reference)) in enumerate(_sources(env, args.smoke).items()):
        if mode not in modes:
            continue
        filters = _filters(env, source, reference)
        results[mode] = fuzz_mode(filters, path, cases, args.seed + 1000 * i, mode)
    print(_table(results))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"command": " ".join(["python benchmarks/fuzz_filter.py", *_argv(args)])}
    meta.update(machine=platform.machine(), python=platform.python_version())
    args.out.write_text(json.dumps({"meta": meta, "modes": results}, indent=2) + "\n")
    print(f"wrote {args.out}")


def _argv(args: argparse.Namespace) -> list[str]:
    modes = [] if args.modes == ",".join(MODES) else [f"--modes {args.modes}"]
    return [
        *(["--smoke"] if args.smoke else [f"--cases {args.cases}", f"--seed {args.seed}"]),
        *modes,
    ]


def _table(results: dict[str, dict[str, Any]]) -> str:
    head = "| mode | cases | " + " | ".join(DEFECTS) + " | statuses |"
    lines = [head, "|" + "---|" * (len(DEFECTS) + 3)]
    for mode, r in results.items():
        statuses = ", ".join(f"{k} {v}" for k, v in sorted(r["statuses"].items()))
        counts = " | ".join(str(r["defects"][d]) for d in DEFECTS)
        lines.append(f"| {mode} | {r['cases']} | {counts} | {statuses} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
