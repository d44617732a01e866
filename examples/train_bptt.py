"""Train the BPTT baseline (the analytic policy gradient through whole episodes, no critic).

    python examples/train_bptt.py --env cartpole_swingup --epochs 100 --num-envs 32 --out runs/bptt

The same trainer as SHAC with ``--critic false`` and a window of one whole episode (``--horizon``
defaults to the env's episode length); every other flag of ``examples/train_shac.py`` applies.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from train_shac import main  # noqa: E402

from torchrl_shac._validation import is_int  # noqa: E402
from torchrl_shac.envs import get_env_class  # noqa: E402


def episode_horizon(argv: list[str]) -> dict:
    """``{"horizon": episode length}`` of the env on the command line (``--env``, and
    ``episode_length`` in ``--env-kwargs``), parsed as the trainer's own parser does (``--env=ant``,
    the last ``--env`` wins); ``{}`` for an unknown env or a bad ``--env-kwargs`` / ``episode_length``,
    which the trainer then reports under their own names."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--env", default="cartpole_swingup")
    pre.add_argument("--env-kwargs", default="{}")
    known, _ = pre.parse_known_args(argv)
    try:
        length = json.loads(known.env_kwargs).get("episode_length")
        length = get_env_class(known.env).default_episode_length if length is None else length
    except (ValueError, AttributeError):
        return {}
    return {"horizon": length} if is_int(length) and length >= 1 else {}


if __name__ == "__main__":
    argv = sys.argv[1:]
    main(argv, critic=False, critic_minibatches=1, out_dir="runs/bptt", epochs=100, **episode_horizon(argv))
