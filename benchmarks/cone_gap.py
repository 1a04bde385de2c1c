"""How far the filter's fast path is from the exact second-order cone, on a saved gpcbf-eval run.

Replays the ``gp`` run of a ``gpcbf-eval`` output folder (its ``uncertainty.npz``, an affine
model, and ``trajectories.npz``; default ``docs/results``, written by ``make figures``) on the
default Track scenario's obstacle and reports, over the steps where the filter acts:

* the triangle inequality at zero against the exact cone: ``sum_j s_j |y_j| / ||R y||`` at the
  applied torque (median, p10, p90);
* the mean correction ``||u - u_nom||`` of the exact cone program (``solve_cone_qp``, cvxpy +
  Clarabel; every ``--stride``-th active step), of the fast path (``bound_centre="nominal"``)
  and of the triangle bound at zero (``"origin"``).

    make figures && python benchmarks/cone_gap.py
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from gpcbf_gym.envs import ArmObstacleEnv
from gpcbf_gym.learning import AffineGPUncertainty, load_uncertainty
from gpcbf_gym.safety import FilterConfig, GPHOCBFFilter, solve_cone_qp


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, default=Path("docs/results"), help="gpcbf-eval output")
    parser.add_argument("--stride", type=int, default=8, help="cone program on every n-th step")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/cone_gap.json"))
    args = parser.parse_args()
    model = load_uncertainty(args.run / "uncertainty.npz")
    if not isinstance(model, AffineGPUncertainty):
        raise SystemExit(f"{args.run} holds no affine model: nothing to compare with a cone")
    with np.load(args.run / "trajectories.npz") as runs:
        X, U_nom, U_safe = runs["gp/0/x"], runs["gp/0/u_nominal"], runs["gp/0/u_safe"]
    env = ArmObstacleEnv(task="track")
    filters = {
        centre: GPHOCBFFilter(
            env.nominal_model,
            [env.obstacle],
            model,
            FilterConfig(bound_centre=centre),
            control_dt=env.control_dt,
        )
        for centre in ("nominal", "origin")
    }
    k = model.k_delta
    corrections: dict[str, list[float]] = {"cone": [], "nominal": [], "origin": []}
    ratios: list[float] = []
    active = 0
    for x, u_nom, u_applied in zip(X, U_nom, U_safe, strict=True):
        if np.max(np.abs(u_applied - u_nom)) < 1e-9:
            continue
        rows = filters["origin"].rows(x)
        assert rows.bounds.cone is not None
        _, cov, _ = rows.bounds.cone
        y = np.concatenate([[1.0], u_applied])
        triangle = np.sqrt(np.einsum("kjj->kj", cov)) @ np.abs(y)
        ratios.append(float(triangle[0] / np.sqrt(y @ cov[0] @ y)))
        active += 1
        if active % args.stride:
            continue
        flt = filters["nominal"]
        cone_rows = flt.rows(x, np.clip(u_nom, -flt.limits, flt.limits))
        u_cone = solve_cone_qp(cone_rows, u_nom, flt._cost_weight(cone_rows), flt.limits)
        if u_cone is None:
            continue
        corrections["cone"].append(float(np.linalg.norm(u_cone - u_nom)))
        for name, f in filters.items():
            corrections[name].append(float(np.linalg.norm(f.filter(x, u_nom)[0] - u_nom)))
    result: dict[str, Any] = {
        "run": str(args.run),
        "k_delta": k,
        "active_steps": active,
        "triangle_over_cone_std": {
            "median": float(np.median(ratios)),
            "p10": float(np.percentile(ratios, 10)),
            "p90": float(np.percentile(ratios, 90)),
        },
        "compared_steps": len(corrections["cone"]),
        "mean_correction_nm": {name: float(np.mean(v)) for name, v in corrections.items()},
    }
    t = result["triangle_over_cone_std"]
    print(
        f"{active} active steps; triangle / cone std at the applied torque: median "
        f"{t['median']:.2f} (p10 {t['p10']:.2f}, p90 {t['p90']:.2f})"
    )
    print(f"mean correction on {result['compared_steps']} of them (Nm):")
    for name, value in result["mean_correction_nm"].items():
        print(f"  {name:8s} {value:.3f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
