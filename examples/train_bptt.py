"""Train the BPTT baseline (the analytic policy gradient through whole episodes, no critic).

    python examples/train_bptt.py --env cartpole_swingup --epochs 100 --num-envs 32 --out runs/bptt

The same trainer as SHAC with ``--critic false`` and a window of one whole episode (``--horizon``
defaults to the env's episode length); every other flag of ``examples/train_shac.py`` applies.
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from train_shac import main  # noqa: E402

from torchrl_shac.envs import get_env_class  # noqa: E402

if __name__ == "__main__":
    argv = sys.argv[1:]
    env = next((argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--env"), "cartpole_swingup")
    horizon = get_env_class(env).default_episode_length
    main(argv, critic=False, horizon=horizon, critic_minibatches=1, out_dir="runs/bptt", epochs=100)
