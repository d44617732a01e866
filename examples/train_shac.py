"""Train SHAC on a differentiable Warp env.

    python examples/train_shac.py --env ENV --epochs E --num-envs N --seed S --device DEV --out DIR

Every field of ``torchrl_shac.trainers.SHACConfig`` can be overridden the same way
(``--actor-lr 2e-3``, ``--actor-hidden 128,64,32``, ``--logger wandb``); ``--help`` lists them with
their defaults, which are DiffRL's per-env SHAC settings. Writes logs, checkpoints (resumable:
rerun the same command) and ``DIR/summary.json``.
"""

from __future__ import annotations

import json
import sys

from torchrl_shac.trainers import SHACTrainer, config_from_args


def main(argv: list[str] | None = None, **defaults) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    # --out is the documented short form of --out-dir
    argv = ["--out-dir" if a == "--out" else a for a in argv]
    defaults.setdefault("out_dir", "runs/shac")
    cfg = config_from_args(argv, **defaults)
    summary = SHACTrainer(cfg).train()
    keys = ["env", "optimizer", "epochs", "env_steps", "wall_clock_s", "initial_eval_reward", "final_eval_reward"]
    print(json.dumps({k: summary[k] for k in keys}, indent=2))
    return summary


if __name__ == "__main__":
    main()
