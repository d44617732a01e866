"""Atomic, resumable checkpoints."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

__all__ = ["save_checkpoint", "load_checkpoint", "rng_state", "set_rng_state"]


def save_checkpoint(state: dict[str, Any], path: str | os.PathLike) -> Path:
    """Write ``state`` with ``torch.save`` to a temporary file, then rename it over ``path``.

    A crash while writing never leaves a truncated checkpoint behind.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device | None = None) -> dict[str, Any]:
    """Load a checkpoint written by :func:`save_checkpoint`.

    Raises:
        FileNotFoundError: with the path, if there is none.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}; train first or pass resume=False.")
    return torch.load(path, map_location=map_location, weights_only=False)


def rng_state(device: torch.device, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
    """The random state a run needs to continue bitwise: torch's CPU generator, ``generator``
    (e.g. an env's own) if given, and on CUDA the device's default generator."""
    state = {"torch": torch.get_rng_state()}
    if generator is not None:
        state["env"] = generator.get_state()
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def set_rng_state(
    state: dict[str, torch.Tensor], device: torch.device, generator: torch.Generator | None = None
) -> None:
    """Restore what :func:`rng_state` returned.

    The states are CPU byte tensors; a checkpoint loaded with ``map_location="cuda"`` moves them
    to the GPU, so they are brought back to the CPU here (the generators accept nothing else).
    """
    torch.set_rng_state(state["torch"].cpu())
    if generator is not None and "env" in state:
        generator.set_state(state["env"].cpu())
    if "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"].cpu(), device)
