"""Hyperparameters per algorithm for the Reach task, in one place (rl-zoo style).

They are for ``gpcbf-train``'s default action interface: joint-velocity commands held for 10
control steps (a 50 Hz agent on the 500 Hz env, 100 agent steps per 2 s episode, dense reward
``-sum of tool distances`` over the held steps). The choices follow rl-zoo's settings for
PyBullet reaching tasks, scaled to a 2-core machine (one gradient step per agent step for the
off-policy methods, ``gamma = 0.98`` for the 100-step horizon). SAC is the one measured on four
seeds: 100k agent steps unfiltered reach the goal in 40-72 % of 50 evaluation episodes per seed
(README, "Safe exploration: what was measured"; every run in ``docs/safe_exploration.md``).
PPO and TD3 run with these settings but were not tuned; TD3 was measured on one seed and learned
little (14-24 % training success at 100k steps), PPO not at all. The same settings are used
for ``--action torque``, which was not shown to learn (``docs/safe_exploration.md``).
"""

from __future__ import annotations

from typing import Any

HYPERPARAMS: dict[str, dict[str, Any]] = {
    "ppo": {
        "n_steps": 2000,
        "batch_size": 250,
        "n_epochs": 10,
        "learning_rate": 3e-4,
        "gamma": 0.98,
        "gae_lambda": 0.95,
        "clip_range": 0.2,
        "ent_coef": 0.0,
        "policy_kwargs": {"net_arch": [128, 128], "log_std_init": -1.0},
    },
    "sac": {
        "learning_rate": 3e-4,
        "buffer_size": 300_000,
        "learning_starts": 1_000,
        "batch_size": 256,
        "tau": 0.005,
        "gamma": 0.98,
        "train_freq": 1,
        "gradient_steps": 1,
        "policy_kwargs": {"net_arch": [256, 256]},
    },
    "td3": {
        "learning_rate": 1e-3,
        "buffer_size": 300_000,
        "learning_starts": 1_000,
        "batch_size": 256,
        "gamma": 0.98,
        "train_freq": 1,
        "gradient_steps": 1,
        "action_noise_std": 0.1,
        "policy_kwargs": {"net_arch": [256, 256]},
    },
}
"""Keyword arguments of each SB3 algorithm (``action_noise_std``: TD3's NormalActionNoise std)."""

SMOKE_OVERRIDES: dict[str, dict[str, Any]] = {
    "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1},
    "sac": {"learning_starts": 32, "batch_size": 32, "buffer_size": 1_000},
    "td3": {"learning_starts": 32, "batch_size": 32, "buffer_size": 1_000},
}
"""Tiny settings for ``--smoke`` runs (tests and CI)."""
