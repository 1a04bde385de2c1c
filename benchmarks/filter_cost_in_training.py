"""Where the gp filter's time goes inside a real training run (the wall gap of a learner).

Runs ``gpcbf-train`` (one process, one core, as ``benchmarks/safe_exploration.py`` runs it) for
``--timesteps`` agent steps with and without the gp filter, timing every control step's parts
in place: the filter call (:meth:`GPHOCBFFilter.filter <gpcbf_gym.safety.GPHOCBFFilter.
filter>`), split by what it did (screened at each level, or the exact posterior and then inactive
or a QP), the :class:`~gpcbf_gym.wrappers.SafetyFilter` step around it (filter, env step,
learning from the step, the report) and the velocity command's tracker (the velocity shield and
the PID). It prints a table per control step and writes JSON, with the two runs' wall time per
episode after SB3's ``learning_starts`` (the first 20 episodes left out).

Inside a run the learner's gradient steps share the core and its caches with the filter, so the
parts cost more than on the bench (``bench_learner_step.py``, the env alone). The runs are
short and early in training: the split, not the ratio of a 100k-step run, is the point.

    python benchmarks/filter_cost_in_training.py --algo td3 --timesteps 6000 \
        --residual-scale 0.5 --residual-gate 0.1
    python benchmarks/filter_cost_in_training.py --smoke
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

from gpcbf_gym.train import _monitor_rows

RESULTS = Path(__file__).parent / "results"


def _child(out: Path, train_argv: list[str]) -> None:
    """Train with timing hooks on the filter, its wrapper and the command tracker; write the
    totals to ``out/timing.json``."""
    from gpcbf_gym.agents.velocity_command import VelocityCommandTracker
    from gpcbf_gym.safety.filter import GPHOCBFFilter
    from gpcbf_gym.train import main
    from gpcbf_gym.wrappers.safety_filter import SafetyFilter

    calls: Counter[str] = Counter()
    seconds: defaultdict[str, float] = defaultdict(float)
    filter_call = GPHOCBFFilter.filter

    def timed_filter(self: GPHOCBFFilter, x: Any, u: Any) -> Any:
        start = time.perf_counter()
        result = filter_call(self, x, u)
        elapsed = time.perf_counter() - start
        report = result[1]
        if report.screened:
            kind = f"screened, level {report.screen_level}"
            kind += ", mean bounded" if report.screen_bounded_mean else ""
        else:
            kind = "exact posterior, " + report.solver_status.split(":")[0]
        calls[kind] += 1
        seconds[kind] += elapsed
        return result

    def timed(method: Any, key: str) -> Any:
        def wrapper(self: Any, *args: Any) -> Any:
            start = time.perf_counter()
            result = method(self, *args)
            seconds[key] += time.perf_counter() - start
            calls[key] += 1
            return result

        return wrapper

    GPHOCBFFilter.filter = timed_filter  # type: ignore[method-assign,assignment]
    SafetyFilter.step = timed(SafetyFilter.step, "safety filter step")  # type: ignore[method-assign]
    VelocityCommandTracker.action = timed(  # type: ignore[method-assign]
        VelocityCommandTracker.action, "command tracker (shield + PID)"
    )
    code = main(train_argv)
    if code:
        raise SystemExit(code)
    record = {key: {"calls": calls[key], "seconds": seconds[key]} for key in seconds}
    (out / "timing.json").write_text(json.dumps(record, indent=2))


def _episode_seconds(out: Path, skip: int) -> float:
    """Mean wall time per episode after the first ``skip`` episodes, s (the run's Monitor
    log in ``out``)."""
    times = [row["t"] for row in _monitor_rows(out)]
    if len(times) <= skip + 1:
        return float("nan")
    return (times[-1] - times[skip]) / (len(times) - 1 - skip)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", default="td3")
    parser.add_argument("--timesteps", type=int, default=6000, help="agent steps per run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--residual-scale", default="0.5", help="gpcbf-train --residual-scale")
    parser.add_argument("--residual-gate", default="0.1", help="gpcbf-train --residual-gate")
    parser.add_argument(
        "--uncertainty",
        type=Path,
        default=RESULTS / "safe_exploration" / "reach_gated_td3.gpu.npz",
        help="the gp filter's model file (fitted by gpcbf-train if missing)",
    )
    parser.add_argument(
        "--smoke", action="store_true", help="200 agent steps of gpcbf-train --smoke, no JSON"
    )
    parser.add_argument(
        "--out", type=Path, default=RESULTS / "filter_cost_in_training.json", help="JSON"
    )
    parser.add_argument("--child", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        _child(Path(args.child[0]), args.child[1:])
        return
    skip = 0 if args.smoke else 20
    timesteps = 200 if args.smoke else args.timesteps
    per_run: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        processes = {}
        for filter_mode in ("gp", "none"):  # side by side, one core each
            out = Path(tmp) / filter_mode
            out.mkdir()
            train_argv = [
                *("--algo", args.algo, "--filter", filter_mode, "--seed", str(args.seed)),
                *("--timesteps", str(timesteps), "--out", str(out)),
                *("--residual-scale", args.residual_scale, "--residual-gate", args.residual_gate),
                *(["--smoke"] if args.smoke else []),
                *(
                    ["--uncertainty", str(args.uncertainty)]
                    if filter_mode == "gp" and args.uncertainty.exists() and not args.smoke
                    else []
                ),
            ]
            command = [sys.executable, __file__, "--child", str(out), *train_argv]
            processes[filter_mode] = (out, subprocess.Popen(command))
        for filter_mode, (out, process) in processes.items():
            if process.wait():
                raise SystemExit(f"the {filter_mode} run failed (exit {process.returncode})")
            timing = json.loads((out / "timing.json").read_text())
            per_run[filter_mode] = {
                "episode_s": _episode_seconds(out, skip),
                "timing": timing,
            }
    control_steps = per_run["gp"]["timing"]["command tracker (shield + PID)"]["calls"]
    gp_episode, none_episode = per_run["gp"]["episode_s"], per_run["none"]["episode_s"]
    print(f"\n{args.algo}, {timesteps} agent steps, {control_steps} control steps")
    print(
        f"wall per episode after the first {skip}: gp {gp_episode:.3f} s, none "
        f"{none_episode:.3f} s ({gp_episode / none_episode:.2f}x)\n"
    )
    print("| part (gp run) | share of control steps | per call, ms | per control step, ms |")
    print("|---|---|---|---|")
    rows = []
    for name, entry in sorted(per_run["gp"]["timing"].items(), key=lambda e: -e[1]["seconds"]):
        per_call = 1e3 * entry["seconds"] / max(entry["calls"], 1)
        per_step = 1e3 * entry["seconds"] / control_steps
        share = entry["calls"] / control_steps
        rows.append(
            {"part": name, **entry, "per_call_ms": per_call, "per_control_step_ms": per_step}
        )
        print(f"| {name} | {100 * share:.1f} % | {per_call:.3f} | {per_step:.3f} |")
    tracker = per_run["none"]["timing"]["command tracker (shield + PID)"]
    pid_ms = 1e3 * tracker["seconds"] / tracker["calls"]
    print(f"| (none run) command tracker (PID) | 100 % | {pid_ms:.3f} | {pid_ms:.3f} |")
    if args.smoke:
        return
    args.out.write_text(
        json.dumps(
            {
                "command": " ".join(
                    ["python benchmarks/filter_cost_in_training.py", *sys.argv[1:]]
                ),
                "algo": args.algo,
                "timesteps": args.timesteps,
                "control_steps": control_steps,
                "episode_s": {"gp": gp_episode, "none": none_episode},
                "gp_parts": rows,
                "none_tracker_ms": pid_ms,
            },
            indent=2,
        )
    )
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
