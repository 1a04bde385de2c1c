"""``gpcbf-sweep``: run many scenarios on Ray and summarise safety and usefulness per controller.

gpcbf-sweep                                   # make sweep: 100 random Track + 50 Reach
gpcbf-sweep --scenarios scenarios.json --controllers nominal,gp,oracle
gpcbf-sweep --scenarios random:20:reach --eval-args="--gp-model interval"
gpcbf-sweep --smoke                           # 1 Track + 1 Reach, short episodes
"""

from __future__ import annotations

import argparse
import platform
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from gpcbf_gym.cli_errors import USER_ERRORS, report_user_error
from gpcbf_gym.scenarios import scenarios_from
from gpcbf_gym.sweep.report import scenario_rows, write_outputs
from gpcbf_gym.sweep.runner import run_sweep, scenario_argv

DEFAULT_SCENARIOS = "random:100:track,random:50:reach"
SWEEP_OWNED = (
    "--out",
    "--controllers",
    "--scenario",
    "--smoke",
    "--env",
    "--seed",
    "--episodes",
    "--robot",
)
"""gpcbf-eval options the sweep sets itself (per scenario or from its own options)."""
SMOKE_SCENARIOS = "random:1:track,random:1:reach"


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface (every option with its default)."""
    p = argparse.ArgumentParser(
        prog="gpcbf-sweep",
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "--scenarios",
        default=DEFAULT_SCENARIOS,
        help="comma-separated sources: random:N:TASK[:ROBOT][:SCENE] (TASK track or reach, "
        "seeded draws from gpcbf_gym.sweep.RANDOM_RANGES; SCENE tabletop adds a table, two "
        "boxes and the joint limits, mujoco and sensed draw plant effects and sensing on MuJoCo "
        "and on PyBullet) and JSON files (a list of scenarios or a grid; fields in "
        "gpcbf_gym/scenarios.py)",
    )
    p.add_argument("--seed", type=int, default=0, help="draw seed of the random: sources")
    p.add_argument(
        "--robot",
        default="ur3",
        help="the arm of the random: sources that name none (random:N:TASK:ROBOT does): a name "
        "of gpcbf_gym.robot.ROBOTS, any (one drawn per scenario) or all (every arm)",
    )
    p.add_argument(
        "--controllers",
        default="nominal,gp,oracle",
        help="gpcbf-eval --controllers for every scenario (ratios need nominal and oracle)",
    )
    p.add_argument(
        "--eval-args",
        default="",
        help='further gpcbf-eval options for every scenario, written with "=": '
        '--eval-args="--gp-model interval"',
    )
    p.add_argument("--workers", type=int, default=2, help="local Ray CPUs, one scenario each")
    p.add_argument(
        "--address",
        default=None,
        help="join this Ray cluster (e.g. auto, or HOST:6379) instead of starting a local one",
    )
    p.add_argument(
        "--out", type=Path, default=Path("results/sweep"), help="folder for every output"
    )
    p.add_argument("--smoke", action="store_true", help=f"{SMOKE_SCENARIOS}, gpcbf-eval --smoke")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the sweep; exit status 2 with one line on stderr for a user's error."""
    words = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(words)
    try:
        return _sweep(args, "gpcbf-sweep " + shlex.join(words))
    except USER_ERRORS as error:
        return report_user_error("gpcbf-sweep", error)


def _sweep(args: argparse.Namespace, command: str) -> int:
    started = time.perf_counter()
    sources = SMOKE_SCENARIOS if args.smoke else args.scenarios
    scenarios = scenarios_from(sources, args.seed, args.robot)
    extra = shlex.split(args.eval_args)
    owned = sorted({w.split("=")[0] for w in extra} & set(SWEEP_OWNED))
    if owned:
        raise ValueError(f"--eval-args may not set {owned}: the sweep sets them per scenario")
    results = run_sweep(
        scenarios,
        args.controllers,
        args.out,
        extra,
        smoke=args.smoke,
        workers=args.workers,
        address=args.address,
        progress=not args.no_progress,
    )
    rows = scenario_rows(scenarios, results)
    commands = {s["name"]: scenario_argv(s, args.controllers, extra, args.smoke) for s in scenarios}
    header = {
        "command": command,
        "scenarios": sources,
        "seed": args.seed,
        "robot": args.robot,
        "controllers": args.controllers,
        "eval_args": extra,
        "resumed": sum(1 for r in results if r.get("resumed")),
        "errors": sum(1 for r in results if "error" in r),
        "wall_time_s": time.perf_counter() - started,
        "machine": platform.platform(),
    }
    report = write_outputs(args.out, rows, commands, header)
    print((args.out / "summary.md").read_text())
    for failure in report["failures"]:
        print(f"{failure['scenario']} {failure['controller']}: {', '.join(failure['reasons'])}")
    print(f"wrote {args.out}/summary.json, summary.md, scenarios.json/csv, failures.md, sweep.png")
    return 1 if header["errors"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
