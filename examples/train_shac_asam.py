"""Train SHAC-ASAM (SHAC with adaptive sharpness-aware minimisation): the package's main job.

Default: Cartpole swing-up on the CPU, a few minutes::

    python examples/train_shac_asam.py

The paper's settings on a GPU::

    python examples/train_shac_asam.py --env ant --rho 0.75 --device cuda:0 --out runs/ant_asam
    python examples/train_shac_asam.py --env humanoid --rho 0.75 --device cuda:0 --out runs/humanoid_asam

Same CLI conventions and ``summary.json`` as ``examples/train_shac.py``; ``--optimizer looksam``
selects the cheaper LookSAM-ASAM variant (a second pass only every ``--looksam-k`` epochs).

Defaults of this script on top of the config's (every one can be overridden on the command line):
``--rho 0.1`` for every env (the config's own default is 0.05; the paper uses 0.75 on Ant and
Humanoid: pass it), ``--out runs/shac_asam``, and, only when no ``--env`` is given, the short CPU
run (``--epochs 150 --num-envs 32 --eval-interval 25``); with an explicit ``--env`` the env's
DiffRL defaults apply (for Cartpole: 500 epochs of 64 worlds).
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from train_shac import main  # noqa: E402

if __name__ == "__main__":
    argv = sys.argv[1:]
    # CPU default: a Cartpole run that finishes in a few minutes
    defaults = dict(optimizer="asam", rho=0.1, out_dir="runs/shac_asam")
    if not any(a == "--env" or a.startswith("--env=") for a in argv):
        defaults.update(epochs=150, num_envs=32, eval_interval=25)
    main(argv, **defaults)
