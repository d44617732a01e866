"""Measured sharpness of the nine session-3 Ant policies (run on a CPU; no GPU needed).

    python docs/data/h200_2026-12-12_s3/sharpness.py [RHO]  ->  docs/data/h200_2026-12-12_s3/sharpness.json
                                                                (sharpness_rho<RHO>.json for RHO != 0.05)

For each ``runs/ant_*_s*/best_policy.pt`` next to this script,
:func:`torchrl_shac.evaluation.sharpness.policy_sharpness` at the study's defaults (ASAM's adaptive
ball, ``rho = 0.05``, ``eta = 0.01``; 64 worlds, a 32-step warm-up then a 32-step window; 16
random directions; the first-order adversarial direction refined by 3 ascent steps) — what
``python -m torchrl_shac.evaluation`` computes unless ``--sharpness-rho -1`` (the device run
skipped it for lack of time).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from torchrl_shac.evaluation.policies import load_policy
from torchrl_shac.evaluation.sharpness import policy_sharpness

HERE = Path(__file__).resolve().parent


def main() -> None:
    rho = float(sys.argv[1]) if len(sys.argv) > 1 else 0.05
    path = HERE / ("sharpness.json" if rho == 0.05 else f"sharpness_rho{rho:g}.json")
    out = {}
    for run in sorted((HERE / "runs").glob("ant_*_s*")):
        t0 = time.perf_counter()
        policy = load_policy(run / "best_policy.pt", "cpu")
        out[run.name] = policy_sharpness("ant", policy, rho=rho, device="cpu", seed=0)
        out[run.name]["seconds"] = time.perf_counter() - t0
        print(run.name, {k: round(v, 4) if isinstance(v, float) else v for k, v in out[run.name].items()}, flush=True)
        path.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
