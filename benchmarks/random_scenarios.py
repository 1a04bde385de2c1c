"""Safety and usefulness of the filter over seeded random scenarios, per GP model.

Draws ``--track`` Track and ``--reach`` Reach scenarios (the useful-safety issue's ranges):
obstacle centre moved by up to 2 cm sideways and -3..+1 cm in height and radius 0.6-1.4x (Track;
Reach samples its own obstacle per episode), nominal mass scale 0.60-0.95, Coriolis scale
0.70-1.00, an unknown payload (none in half the scenarios, else 0.1-0.8 kg), acceleration noise
0-0.05 rad/s^2. Each scenario runs ``gpcbf-eval`` in-process: once with the ``nominal`` and
``oracle`` filters, and once per ``--gp-models`` entry (:data:`GP_VARIANTS`) with the ``gp``
filter (its own data: gpcbf-eval's default baseline episodes, 2 on Track and 6 on Reach, with
seed 10,000 + scenario seed; evaluated on 1 episode on Track, 2 on Reach).

Per scenario and controller: steps inside the obstacle, minimum distance, infeasible steps,
tracking RMSE, success (Reach), mean correction ``||u_safe - u_nom||``. Summary per controller:
scenarios with a step inside, infeasible steps, success, tracking RMSE over nominal's and
correction over the oracle's (median and worst), and every scenario that entered, went
infeasible, tracked worse than 1.3x nominal or corrected more than 3x the oracle, with the
``gpcbf-eval`` command that reproduces it. Resumable: a scenario whose ``results.json`` exists
is read, not run again.

    python benchmarks/random_scenarios.py                         # 30 Track + 10 Reach
    python benchmarks/random_scenarios.py --track 4 --reach 2 --gp-models affine
    python benchmarks/random_scenarios.py --smoke                 # 1 + 1, short episodes
"""

from __future__ import annotations

import argparse
import json
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from gpcbf_gym.scenarios import TASKS
from gpcbf_gym.scenarios import draw as sweep_draw

FLAGS = {"rmse_ratio": 1.3, "intervention_ratio": 3.0}
GP_VARIANTS = {
    "interval": ["--gp-model", "interval"],
    "affine-state-offline": [
        *("--gp-model", "affine", "--gain-kernel", "state", "--online-window", "0"),
    ],
    "affine-state": ["--gp-model", "affine", "--gain-kernel", "state"],
    "affine": ["--gp-model", "affine"],
    "affine-anchored-all": [
        *("--gp-model", "affine", "--posterior", "anchored", "--n-train", "100000"),
    ],
    "affine-calibrated": ["--gp-model", "affine", "--calibration-episodes", "1"],
}
"""``--gp-models`` entries and their gpcbf-eval options: the paper's interval model; the affine
model with its input-gain kernels on the whole state ``[q, qd]``, without and with online
conditioning (the defaults of the two earlier releases); the affine model as it is now (gain
kernels on the pose ``q``, conditioned online); and that model on all its collected data (not
a random 400) with the anchored posterior (exact mean, covariance never below the exact one);
the default model with its variances calibrated on one held-out baseline episode
(:mod:`gpcbf_gym.learning.calibration`)."""


def draw(index: int, task: str, seed: int) -> dict[str, Any]:
    """Scenario ``index`` of ``task`` (``track`` or ``reach``): the gpcbf-eval options (the
    draw of ``gpcbf-sweep``'s ``random:N:TASK``, :func:`gpcbf_gym.sweep.draw`)."""
    scenario = sweep_draw(index, task, seed)
    scenario.pop("name")
    return {"env": TASKS[scenario.pop("task")], **scenario}


def eval_argv(scenario: dict[str, Any], controllers: str, gp_model: str, smoke: bool) -> list[str]:
    """The gpcbf-eval command line for a scenario (without ``--out``)."""
    argv = ["--env", scenario["env"], "--controllers", controllers]
    for key in ("mass_scale", "coriolis_scale", "payload", "noise", "seed", "episodes"):
        argv += [f"--{key.replace('_', '-')}", str(scenario[key])]
    if "obstacle_center" in scenario:
        argv += ["--obstacle-center", ",".join(str(v) for v in scenario["obstacle_center"])]
        argv += ["--obstacle-radius", str(scenario["obstacle_radius"])]
    if "gp" in controllers.split(","):
        argv += GP_VARIANTS[gp_model]
    return argv + (["--smoke"] if smoke else [])


def _run(job: tuple[list[str], str]) -> dict[str, Any]:
    """One gpcbf-eval run in this process (one BLAS and torch thread), or its saved result."""
    argv, out = job
    path = Path(out) / "results.json"
    if path.is_file():
        return _essentials(json.loads(path.read_text()))
    import torch
    from threadpoolctl import threadpool_limits

    from gpcbf_gym.eval_cli import config_from_argv
    from gpcbf_gym.evaluate import evaluate, write_results

    torch.set_num_threads(1)
    with threadpool_limits(1):
        return _essentials(write_results(evaluate(config_from_argv(argv)), Path(out)))


def _essentials(output: dict[str, Any]) -> dict[str, Any]:
    """The per-controller numbers, and for gp runs the held-out row coverage on its own runs."""
    controllers = dict(output["controllers"])
    coverage = output.get("uncertainty", {}).get("coverage_on_gp", {})
    if "gp" in controllers:
        controllers["gp"] = {
            **controllers["gp"],
            "row_coverage": coverage.get("row_lower_bound_holds", np.nan),
            "delta_coverage": coverage.get("Delta_in_2std", np.nan),
        }
    return controllers


def scenario_row(scenario: dict[str, Any], runs: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Per-controller numbers of one scenario, with the ratios to nominal and oracle."""
    nominal, oracle = runs["nominal"], runs["oracle"]
    row: dict[str, Any] = {"scenario": scenario, "controllers": {}}
    for name, r in runs.items():
        row["controllers"][name] = {
            **{k: r[k] for k in ("violation_steps", "min_distance_m", "infeasible_steps")},
            **{k: r[k] for k in ("tracking_rmse_m", "mean_intervention_nm", "success")},
            "row_coverage": r.get("row_coverage", np.nan),
            "delta_coverage": r.get("delta_coverage", np.nan),
            "rmse_ratio": r["tracking_rmse_m"] / nominal["tracking_rmse_m"],
            "intervention_ratio": r["mean_intervention_nm"]
            / max(oracle["mean_intervention_nm"], 1e-9),
        }
    return row


def summary(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per controller: counts, medians and worst cases over the scenarios."""
    out: dict[str, dict[str, Any]] = {}
    for name in rows[0]["controllers"]:
        values = [r["controllers"][name] for r in rows]

        def get(key: str, values: list[dict[str, Any]] = values) -> np.ndarray:
            return np.array([v[key] for v in values], dtype=float)

        success = get("success")
        out[name] = {
            "scenarios": len(values),
            "scenarios_inside": int(np.sum(get("violation_steps") > 0)),
            "steps_inside": int(np.sum(get("violation_steps"))),
            "worst_min_distance_m": float(np.min(get("min_distance_m"))),
            "infeasible_steps": int(np.sum(get("infeasible_steps"))),
            "scenarios_infeasible": int(np.sum(get("infeasible_steps") > 0)),
            "success": float(np.nanmean(success)) if np.any(np.isfinite(success)) else None,
            "rmse_ratio_median": float(np.median(get("rmse_ratio"))),
            "rmse_ratio_worst": float(np.max(get("rmse_ratio"))),
            "intervention_ratio_median": float(np.median(get("intervention_ratio"))),
            "intervention_ratio_worst": float(np.max(get("intervention_ratio"))),
            "row_coverage_worst": float(np.min(get("row_coverage"))),
            "delta_coverage_median": float(np.median(get("delta_coverage"))),
            "delta_coverage_worst": float(np.min(get("delta_coverage"))),
        }
    return out


def failures(rows: list[dict[str, Any]], smoke: bool) -> list[dict[str, Any]]:
    """Every (scenario, filter) that entered, went infeasible or was too disruptive."""
    found = []
    for r in rows:
        for name, v in r["controllers"].items():
            reasons = [
                *(["entered"] if v["violation_steps"] > 0 else []),
                *(["infeasible"] if v["infeasible_steps"] > 0 else []),
                *(
                    ["tracking"]
                    if name != "nominal" and v["rmse_ratio"] > FLAGS["rmse_ratio"]
                    else []
                ),
                *(
                    ["correction"]
                    if name.startswith("gp")
                    and v["intervention_ratio"] > FLAGS["intervention_ratio"]
                    else []
                ),
            ]
            if reasons and name != "nominal":
                mode = "gp" if name.startswith("gp") else name
                model = name.split("-", 1)[1] if "-" in name else "interval"
                argv = eval_argv(r["scenario"], mode, model, smoke)
                found.append(
                    {
                        "controller": name,
                        "reasons": reasons,
                        "command": "gpcbf-eval " + " ".join(argv),
                    }
                )
    return found


def markdown(summaries: dict[str, dict[str, dict[str, Any]]]) -> str:
    """One table per task."""
    lines = []
    for task, rows in summaries.items():
        lines += [
            f"**{task}**",
            "",
            "| controller | scenarios with a step inside | steps inside | worst min distance (mm)"
            " | infeasible steps (scenarios) | success | RMSE / nominal (median, worst)"
            " | correction / oracle (median, worst) | row bound holds (worst)"
            " | Delta in ±2σ (median, worst) |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for name, s in rows.items():
            success = "—" if s["success"] is None else f"{s['success']:.2f}"
            worst = s["row_coverage_worst"]
            coverage = "—" if not np.isfinite(worst) else f"{worst:.3f}"
            delta = (s.get("delta_coverage_median", np.nan), s.get("delta_coverage_worst", np.nan))
            delta_text = "—" if not np.isfinite(delta[1]) else f"{delta[0]:.3f}, {delta[1]:.3f}"
            lines.append(
                f"| {name} | {s['scenarios_inside']} / {s['scenarios']} | {s['steps_inside']} | "
                f"{1e3 * s['worst_min_distance_m']:.1f} | {s['infeasible_steps']} "
                f"({s['scenarios_infeasible']}) | {success} | {s['rmse_ratio_median']:.2f}, "
                f"{s['rmse_ratio_worst']:.2f} | {s['intervention_ratio_median']:.2f}, "
                f"{s['intervention_ratio_worst']:.2f} | {coverage} | {delta_text} |"
            )
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--track", type=int, default=30, help="Track scenarios (default 30)")
    parser.add_argument("--reach", type=int, default=10, help="Reach scenarios (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="scenario draw seed (default 0)")
    parser.add_argument(
        "--gp-models",
        default="interval,affine-state-offline,affine-state,affine",
        help=f"gp filters to compare, of {sorted(GP_VARIANTS)} (default all)",
    )
    parser.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    parser.add_argument("--smoke", action="store_true", help="1 + 1 scenarios, short episodes")
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("benchmarks/results/random_scenarios"),
        help="folder for the per-run outputs and the summary (default benchmarks/results/...)",
    )
    args = parser.parse_args()
    counts = {"track": 1, "reach": 1} if args.smoke else {"track": args.track, "reach": args.reach}
    models = [m for m in args.gp_models.split(",") if m]
    unknown = sorted(set(models) - set(GP_VARIANTS))
    if unknown:
        parser.error(f"unknown --gp-models {unknown}; known: {sorted(GP_VARIANTS)}")
    tag = "smoke" if args.smoke else f"seed{args.seed}"
    scenarios = [
        (task, i, draw(i, task, args.seed)) for task, n in counts.items() for i in range(n)
    ]
    jobs, keys = [], []
    for task, i, scenario in scenarios:
        runs = [
            ("nominal,oracle", "interval", "reference"),
            *(("gp", m, f"gp-{m}") for m in models),
        ]
        for controllers, model, name in runs:
            out = args.out / tag / f"{task}{i:03d}" / name
            jobs.append((eval_argv(scenario, controllers, model, args.smoke), str(out)))
            keys.append((task, i, name))
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        results = list(tqdm(pool.map(_run, jobs), total=len(jobs), desc="runs"))
    per: dict[tuple[str, int], dict[str, dict[str, Any]]] = {}
    for (task, i, name), result in zip(keys, results, strict=True):
        slot = per.setdefault((task, i), {})
        if name == "reference":
            slot.update(result)
        else:
            slot[name] = result["gp"]
    rows = {
        task: [scenario_row(s, per[(task, i)]) for t, i, s in scenarios if t == task]
        for task in counts
    }
    summaries = {task: summary(r) for task, r in rows.items() if r}
    found = {task: failures(r, args.smoke) for task, r in rows.items()}
    report = {
        "command": "python benchmarks/random_scenarios.py "
        + (
            "--smoke"
            if args.smoke
            else f"--track {args.track} --reach {args.reach} --seed {args.seed}"
        )
        + f" --gp-models {args.gp_models}",
        "summary": summaries,
        "failures": found,
        "scenarios": rows,
    }
    (args.out / tag).mkdir(parents=True, exist_ok=True)
    (args.out / tag / "summary.json").write_text(json.dumps(report, indent=2) + "\n")
    (args.out / tag / "summary.md").write_text(markdown(summaries))
    print(markdown(summaries))
    for task, listed in found.items():
        for f in listed:
            print(f"{task}: {f['controller']} {','.join(f['reasons'])}: {f['command']}")
    print(f"wrote {args.out / tag}/summary.json, summary.md")


if __name__ == "__main__":
    main()
