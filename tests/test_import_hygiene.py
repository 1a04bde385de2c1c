"""The filter core runs beside a real arm: importing it loads no simulator, learning or RL code."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("pybullet", "torch", "gpytorch", "stable_baselines3", "ray", "matplotlib")
OURS = ("gpcbf_gym.envs", "gpcbf_gym.learning", "gpcbf_gym.wrappers", "gpcbf_gym.agents")


@pytest.mark.parametrize("module", ["gpcbf_gym.safety", "gpcbf_gym.robot", "gpcbf_gym.barrier"])
def test_core_modules_import_no_simulator_learning_or_rl(module: str) -> None:
    code = f"import json, sys; import {module}; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    loaded = json.loads(out.strip().splitlines()[-1])
    heavy = sorted({m.split(".")[0] for m in loaded} & set(HEAVY))
    ours = sorted(m for m in loaded if m.startswith(OURS))
    assert heavy == [] and ours == [], (heavy, ours)
