"""Run scenarios on Ray: one task per scenario, each ``gpcbf-eval`` in-process on one thread.

Local Ray by default (``workers`` CPUs); ``address`` joins a running cluster (``ray start``), whose
nodes need gpcbf-gym installed. Resumable: a scenario whose folder already holds a
``results.json`` made from the same command line is read, not run (a different command line is
an error: remove the folder or choose another ``out``). A scenario that raises is reported with
its error, the others go on.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from gpcbf_gym.scenarios import eval_argv


def scenario_argv(
    scenario: Mapping[str, Any], controllers: str, extra: Sequence[str], smoke: bool
) -> list[str]:
    """The scenario's full ``gpcbf-eval`` command line (without ``--out``)."""
    return [*eval_argv(scenario, controllers, extra), *(["--smoke"] if smoke else [])]


def saved(folder: Path, argv: Sequence[str]) -> dict[str, Any] | None:
    """The essentials of a finished scenario in ``folder``, or None if it has not run.

    Raises:
        ValueError: the folder's results were made from another command line.
    """
    results, command = folder / "results.json", folder / "command.json"
    if not results.is_file():
        return None
    recorded = json.loads(command.read_text()) if command.is_file() else None
    if recorded != list(argv):
        raise ValueError(
            f"{folder} holds results of another command ({recorded}); remove it or use another "
            "--out"
        )
    return essentials(json.loads(results.read_text()), resumed=True)


def essentials(output: Mapping[str, Any], resumed: bool = False) -> dict[str, Any]:
    """What the report reads of a ``gpcbf-eval`` output: per controller its metrics and its
    control steps."""
    steps = {
        name: int(sum(e["steps"] for e in episodes))
        for name, episodes in output["per_episode"].items()
    }
    return {"controllers": output["controllers"], "steps": steps, "resumed": resumed}


def run_scenario(scenario: Mapping[str, Any], argv: Sequence[str], out: str) -> dict[str, Any]:
    """Run one scenario here (one thread) into ``out/<name>``; its essentials, or ``error``."""
    folder = Path(out) / scenario["name"]
    try:
        done = saved(folder, argv)
        if done is not None:
            return done
        import torch
        from threadpoolctl import threadpool_limits

        from gpcbf_gym.eval_cli import config_from_argv
        from gpcbf_gym.evaluate import evaluate, write_results

        config = config_from_argv(argv)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "command.json").write_text(json.dumps(list(argv)))
        torch.set_num_threads(1)
        with threadpool_limits(1):
            output = write_results(evaluate(config), folder)
        return essentials(output)
    except Exception as error:  # one scenario's failure is a result, not the end
        return {"error": f"{type(error).__name__}: {error}"}


def run_sweep(
    scenarios: Sequence[Mapping[str, Any]],
    controllers: str,
    out: Path,
    extra: Sequence[str] = (),
    smoke: bool = False,
    workers: int = 2,
    address: str | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Every scenario's essentials (in the given order), finished ones read from ``out``.

    Raises:
        ValueError: ``workers < 1``, or a folder holding results of another command line.
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    out.mkdir(parents=True, exist_ok=True)
    argvs = [scenario_argv(s, controllers, extra, smoke) for s in scenarios]
    results: list[dict[str, Any] | None] = [
        saved(out / s["name"], argv) for s, argv in zip(scenarios, argvs, strict=True)
    ]
    todo = [i for i, r in enumerate(results) if r is None]
    if todo:
        import ray

        started = not ray.is_initialized()
        if started:  # Ray gives each one-CPU worker OMP_NUM_THREADS=1; the task limits the rest
            ray.init(
                address=address,
                num_cpus=None if address else workers,
                include_dashboard=False,
                log_to_driver=False,
            )
        try:
            task = ray.remote(num_cpus=1)(run_scenario)
            pending = {
                task.remote(dict(scenarios[i]), argvs[i], str(out.resolve())): i for i in todo
            }
            with tqdm(
                total=len(scenarios),
                initial=len(scenarios) - len(todo),
                desc="scenarios",
                disable=not progress,
            ) as bar:
                while pending:
                    ready, _ = ray.wait(list(pending), num_returns=1)
                    for ref in ready:
                        results[pending.pop(ref)] = ray.get(ref)
                        bar.update()
        finally:
            if started:
                ray.shutdown()
    return [r if r is not None else {"error": "not run"} for r in results]
