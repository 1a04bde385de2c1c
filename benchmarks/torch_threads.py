"""Why ``gpcbf-train`` uses one torch thread: an SAC-sized gradient step interleaved with a
gp-filtered env step (GP as in ``gpcbf-train --filter gp``: 3 baseline Reach episodes, N = 400),
with 2 and with 1 torch threads (medians over 300 pairs, one process each).

    python benchmarks/torch_threads.py
"""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np


def _child(threads: int) -> None:
    import gymnasium as gym
    import torch

    import gpcbf_gym  # noqa: F401
    from gpcbf_gym.wrappers import make_gp_filter

    torch.set_num_threads(threads)
    env = make_gp_filter(
        gym.make("gpcbf_gym/UR3ObstacleReach-v0"), episodes=3, n_max=400, iterations=20
    )
    env.reset(seed=1000)
    env.action_space.seed(0)
    layers = [
        torch.nn.Linear(28, 256),
        torch.nn.ReLU(),
        torch.nn.Linear(256, 256),
        torch.nn.ReLU(),
        torch.nn.Linear(256, 1),
    ]
    net = torch.nn.Sequential(*layers)
    optimizer = torch.optim.Adam(net.parameters())
    update, step = [], []
    for _ in range(300):
        start = time.perf_counter()
        loss = net(torch.randn(256, 28)).pow(2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        update.append(time.perf_counter() - start)
        start = time.perf_counter()
        env.step(env.action_space.sample())
        step.append(time.perf_counter() - start)
    print(f"| {threads} | {1e3 * np.median(update):.2f} | {1e3 * np.median(step):.2f} |")


def main() -> None:
    if len(sys.argv) == 3 and sys.argv[1] == "--child":
        _child(int(sys.argv[2]))
        return
    print("| torch threads | SAC-sized update (ms) | gp-filtered env step (ms) |")
    print("|---|---|---|")
    for threads in (2, 1):
        out = subprocess.run(
            [sys.executable, __file__, "--child", str(threads)],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        print(next(line for line in out.splitlines() if line.startswith("|")))


if __name__ == "__main__":
    main()
