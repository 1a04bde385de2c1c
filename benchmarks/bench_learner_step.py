"""The control step a learner pays for, with and without the gp filter.

The training env of ``gpcbf-train`` (``Monitor(JointVelocityAction(RecordSafetyStats(
SafetyFilter(env))))``, the double level behind a filter, the online window of 25) stepped with
uniform random velocity commands, as an exploring agent early in training, with one BLAS thread
as ``gpcbf-train`` sets; the GP is the one ``gpcbf-train`` fits (3 baseline Reach episodes,
N = 400). Variants: no filter, the gp filter with the exact posterior without and with the
screen (``FilterConfig.screen``, ``gpcbf-train``'s default: the share of control steps it let
through is reported, and the share of the steps right after one the filter changed that it did
not let through), the screen skipped on those steps (``FilterConfig.screen_after_qp=False``,
``gpcbf-train --no-screen-after-qp``), and with the anchored posterior (the default refresh
rule, and the kernel metric at 0.2 lengthscales), without and with the screen (the anchored
posterior screens from the exact mean). Prints the median and mean time per control step (an
agent step is 10 of them) and writes JSON. With ``--residual-scale S [--residual-gate R]``
the env is ``gpcbf-train``'s residual interface (the agent's uniform random action a residual on the
scripted commander, which drives to the goal), as in the gated runs of
``docs/safe_exploration.md``; ``--n-max N`` fits the GP on N training points instead of 400.
``--variants`` picks variants (the unfiltered env always runs); ``--interleave`` steps their envs
in turn with the same commands (each with its own copy of the GP), so that the machine's drift
on this shared host hits them alike: the ratios are then steadier than one variant after
another.

    python benchmarks/bench_learner_step.py           # about 2 min
    python benchmarks/bench_learner_step.py --smoke   # seconds
    python benchmarks/bench_learner_step.py --residual-scale 0.5 --residual-gate 0.1 \
        --out benchmarks/results/bench_learner_step_gated.json
    python benchmarks/bench_learner_step.py --residual-scale 0.5 --residual-gate 0.1 \
        --interleave --variants "exact, screened" \
        "exact, screened, no screen after a QP step" \
        --out benchmarks/results/bench_learner_step_gated_interleaved.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from threadpoolctl import threadpool_limits
from tqdm.auto import tqdm

from gpcbf_gym.learning import AffineGPUncertainty, AnchoredConfig
from gpcbf_gym.learning.affine_gp import AffineGP
from gpcbf_gym.train import training_env_fn
from gpcbf_gym.train_config import TrainConfig
from gpcbf_gym.wrappers import find_safety_filter, make_gp_filter

VARIANTS: dict[str, tuple[AnchoredConfig | None, bool]] = {
    "exact": (None, False),
    "exact, screened": (None, True),
    "exact, screened, no screen after a QP step": (None, True),
    "anchored (scaled 0.1)": (AnchoredConfig(), False),
    "anchored (kernel 0.2)": (AnchoredConfig(refresh_metric="kernel", refresh_distance=0.2), False),
    "anchored (kernel 0.2), screened": (
        AnchoredConfig(refresh_metric="kernel", refresh_distance=0.2),
        True,
    ),
}
"""name: (posterior approximation, FilterConfig.screen); the variant named "no screen after a
QP step" trains with ``FilterConfig.screen_after_qp=False``."""

NO_SCREEN_AFTER_QP = "no screen after a QP step"


def _time_steps(
    envs: list[gym.Env[Any, Any]], steps: int, seed: int
) -> list[tuple[list[float], float, float | None]]:
    """Per env of ``envs``: seconds per agent step for ``steps`` random velocity commands
    (after 50 untimed; the same commands for every env, stepped in turn, the order rotating
    so that no env always goes first), the share of the timed control steps the filter's
    screen let through, and the share of those right after a step the filter changed that it
    did not let through (None: none such)."""
    rng = np.random.default_rng(seed)
    for env in envs:
        env.reset(seed=seed)
    reports = [_reports(env) for env in envs]
    times: list[list[float]] = [[] for _ in envs]
    for k in range(50 + steps):
        if k == 50:
            for kept in reports:
                kept.clear()
        action = rng.uniform(-1.0, 1.0, 6)
        for i in np.roll(np.arange(len(envs)), -k):
            start = time.perf_counter()
            _, _, terminated, truncated, _ = envs[i].step(action)
            if k >= 50:
                times[i].append(time.perf_counter() - start)
            if terminated or truncated:
                envs[i].reset()
    out = []
    for timed, kept in zip(times, reports, strict=True):
        screened = [r[0] for r in kept]
        after = [now[0] for before, now in itertools.pairwise(kept) if before[1]]
        out.append(
            (
                timed,
                float(np.mean(screened)) if screened else 0.0,
                1.0 - float(np.mean(after)) if after else None,
            )
        )
    return out


def _reports(env: gym.Env[Any, Any]) -> list[tuple[bool, bool]]:
    """Whether each filter call of ``env``'s safety filter was screened and whether it changed
    the torque, appended as it runs."""
    screened: list[tuple[bool, bool]] = []
    inner = find_safety_filter(env)
    if inner is not None:
        core = inner.filter
        call = core.filter

        def counted(x: Any, u_nom: Any) -> Any:
            u, report = call(x, u_nom)
            screened.append((report.screened, report.intervened))
            return u, report

        core.filter = counted  # type: ignore[method-assign]
    return screened


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=400, help="timed agent steps per variant")
    parser.add_argument("--smoke", action="store_true", help="N = 60, 20 steps")
    parser.add_argument(
        "--n-max", type=int, default=None, help="the GP's training points (default: the fit's 400)"
    )
    parser.add_argument(
        "--residual-scale", type=float, default=0.0, help="gpcbf-train --residual-scale"
    )
    parser.add_argument(
        "--residual-gate", type=float, default=0.0, help="gpcbf-train --residual-gate, m"
    )
    parser.add_argument(
        "--variants",
        nargs="+",
        default=None,
        metavar="NAME",
        help="run only these variants (their names as in the table; 'none' is always run)",
    )
    parser.add_argument(
        "--interleave",
        action="store_true",
        help="step every variant's env in turn, the same command for all, each with its own "
        "copy of the GP (machine drift then hits them alike; default: one after another)",
    )
    parser.add_argument(
        "--out", type=Path, default=Path("benchmarks/results/bench_learner_step.json")
    )
    args = parser.parse_args()
    unknown = sorted(set(args.variants or ()) - set(VARIANTS))
    if unknown:
        parser.error(f"unknown variants {unknown}; known: {sorted(VARIANTS)}")
    steps = 20 if args.smoke else args.steps
    residual = {"residual_scale": args.residual_scale, "residual_gate": args.residual_gate}
    config = TrainConfig(filter="gp", **residual)  # validates the residual options
    fit: dict[str, Any] = {"n_max": 60, "iterations": 10} if args.smoke else {}
    if args.n_max is not None and not args.smoke:
        fit["n_max"] = args.n_max
    rows: list[dict[str, Any]] = []
    with threadpool_limits(1):
        fitted = make_gp_filter(
            gym.make(config.env), episodes=1 if args.smoke else 3, **fit
        ).filter.uncertainty
        assert isinstance(fitted, AffineGPUncertainty)
        chosen = VARIANTS if args.variants is None else {n: VARIANTS[n] for n in args.variants}
        variants: dict[str, tuple[AffineGPUncertainty | None, bool]] = {"none": (None, False)}
        for name, (approximation, screen) in chosen.items():
            gp = AffineGP.from_state(fitted.gp.state()) if args.interleave else fitted.gp
            model = AffineGPUncertainty(gp, fitted.k_delta, approximation=approximation)
            variants[name] = (model, screen)

        def make(name: str) -> gym.Env[Any, Any]:
            model, screen = variants[name]
            run = TrainConfig(
                filter="none" if model is None else "gp",
                screen=screen,
                screen_after_qp=NO_SCREEN_AFTER_QP not in name,
                **residual,
            )
            return training_env_fn(run, model)()

        if args.interleave:
            envs = [make(name) for name in variants]
            timings = _time_steps(envs, steps, seed=0)
            for env in envs:
                env.close()
        else:
            timings = []
            for name in tqdm(variants, desc="variants"):
                env = make(name)
                timings += _time_steps([env], steps, seed=0)
                env.close()
        for name, (timed, screened, unscreened_after_qp) in zip(variants, timings, strict=True):
            per_control = np.array(timed) / config.action_repeat
            rows.append(
                {
                    "variant": name,
                    "N": fitted.gp.n_train,
                    "agent_steps": steps,
                    "control_step_median_ms": 1e3 * float(np.median(per_control)),
                    "control_step_mean_ms": 1e3 * float(np.mean(per_control)),
                    "screened_share": screened,
                    "unscreened_after_a_qp_step": unscreened_after_qp,
                }
            )
    base = rows[0]["control_step_mean_ms"]
    print(f"\nN = {rows[0]['N']}, {steps} agent steps (x{config.action_repeat} control steps)\n")
    print(
        "| variant | control step median (ms) | mean (ms) | mean vs no filter | screened "
        "| not screened after a step the filter changed |"
    )
    print("|---|---|---|---|---|---|")
    for r in rows:
        after = r["unscreened_after_a_qp_step"]
        print(
            f"| {r['variant']} | {r['control_step_median_ms']:.3f} | "
            f"{r['control_step_mean_ms']:.3f} | {r['control_step_mean_ms'] / base:.2f}x | "
            f"{100 * r['screened_share']:.0f} % | "
            f"{'-' if after is None else f'{100 * after:.0f} %'} |"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    command = " ".join(["python benchmarks/bench_learner_step.py", *sys.argv[1:]])
    record = {"command": command, **residual, "interleaved": args.interleave, "rows": rows}
    args.out.write_text(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
