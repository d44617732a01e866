"""Train the PPO baseline (DiffRL's rl_games settings) with TorchRL's ClipPPOLoss, GAE and Collector.

    python examples/train_ppo.py --env ENV --epochs E --num-envs N --seed S --device DEV --out DIR

The env runs without gradients. Every field of ``torchrl_shac.trainers.PPOConfig`` can be overridden
the same way (``--lr 1e-4``, ``--hidden 256,128,64``, ``--shared-network false``, ``--logger wandb``);
``--help`` lists them with their defaults, which are DiffRL's per-env PPO settings (Ant: 2048 envs,
horizon 32, 4 minibatches of 16384, 5 mini-epochs, KL-adaptive lr). Default: Cartpole swing-up on
the CPU in a few minutes. The paper's baselines on a GPU::

    python examples/train_ppo.py --env ant --device cuda:0 --out runs/ant_ppo
    python examples/train_ppo.py --env humanoid --device cuda:0 --out runs/humanoid_ppo

Writes logs (CSV by default), resumable checkpoints (rerun the same command), the best policy
(``DIR/checkpoints/best_policy.pt``, loadable with ``torchrl_shac.trainers.load_ppo_policy``) and
``DIR/summary.json``; prints the summary's main fields as JSON.
"""

from __future__ import annotations

import json
import sys

from torchrl_shac.trainers import PPOConfig, PPOTrainer, config_from_args


def main(argv: list[str] | None = None, **defaults) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    # --out is the documented short form of --out-dir
    argv = ["--out-dir" if a == "--out" else a for a in argv]
    defaults.setdefault("out_dir", "runs/ppo")
    cfg = config_from_args(argv, config_cls=PPOConfig,
                           description="Train the PPO baseline on a Warp env (no gradients through the env).",
                           **defaults)
    summary = PPOTrainer(cfg).train()
    keys = ["env", "algorithm", "epochs", "env_steps", "wall_clock_s", "initial_eval_reward", "final_eval_reward"]
    print(json.dumps({k: summary[k] for k in keys}, indent=2))
    return summary


if __name__ == "__main__":
    main()
