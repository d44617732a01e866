"""Atomic, resumable checkpoints."""

from __future__ import annotations

import contextlib
import hashlib
import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

__all__ = ["save_checkpoint", "load_checkpoint", "rng_state", "set_rng_state"]


def save_checkpoint(state: dict[str, Any], path: str | os.PathLike) -> Path:
    """Write ``state`` with ``torch.save`` to a temporary file, flush it to disk, then rename it
    over ``path``.

    A process killed while writing never leaves a truncated checkpoint behind, nor (the file and
    the directory are fsync'ed) does a machine that loses power after the rename; a failed write
    removes its temporary file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        with open(tmp, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    with contextlib.suppress(OSError):  # not every file system lets a directory be fsync'ed
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    return path


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device | None = None) -> dict[str, Any]:
    """Load a checkpoint written by :func:`save_checkpoint`.

    Raises:
        FileNotFoundError: with the path, if there is none.
        ValueError: naming the path, if the file is not a checkpoint (unreadable, truncated, or not
            a dict).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}; train first or pass resume=False.")
    try:
        state = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as err:  # torch reports a truncated or foreign file without its path
        raise ValueError(f"{path} is not a readable checkpoint ({type(err).__name__}: {err}); delete it to "
                         "start over, or restore it from a copy.") from err
    if not isinstance(state, dict):
        raise ValueError(f"{path} holds a {type(state).__name__}, not a checkpoint dict written by save_checkpoint.")
    return state


def rng_state(
    device: torch.device, generator: torch.Generator | None = None, transforms: Sequence[Any] = ()
) -> dict[str, torch.Tensor]:
    """The random state a run needs to continue bitwise: torch's CPU generator, ``generator``
    (e.g. an env's own) if given, on CUDA the device's default generator, and the own generators
    of ``transforms`` (e.g. :class:`~torchrl_shac.transforms.NoisyActionTransform`; one
    ``transform_i`` entry each that has drawn)."""
    state = {"torch": torch.get_rng_state()}
    if generator is not None:
        state["env"] = generator.get_state()
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    for i, t in enumerate(transforms):
        s = t._generator_state()
        if s is not None:
            state[f"transform_{i}"] = s
    return state


def set_rng_state(
    state: dict[str, torch.Tensor], device: torch.device, generator: torch.Generator | None = None,
    transforms: Sequence[Any] = (),
) -> None:
    """Restore what :func:`rng_state` returned.

    The states are CPU byte tensors; a checkpoint loaded with ``map_location="cuda"`` moves them
    to the GPU, so they are brought back to the CPU here (the generators accept nothing else).

    A state saved on another device type (a GPU run resumed on a CPU, or the reverse) cannot carry
    over: a CUDA generator's state is a seed and an offset, a CPU generator's a Mersenne-Twister
    state. Such a generator is seeded from a hash of the saved state instead (so a resume is still
    reproducible, though not bitwise the run it continues), with a warning naming it.
    """
    torch.set_rng_state(state["torch"].cpu())
    reseeded = []
    if generator is not None and "env" in state:
        env_state = state["env"].cpu()
        try:
            generator.set_state(env_state)
        except RuntimeError:  # a state of the other device type (its size differs)
            generator.manual_seed(_seed_from(env_state))
            reseeded.append(f"the env's {generator.device.type} generator")
    if device.type == "cuda":
        if "cuda" in state:
            torch.cuda.set_rng_state(state["cuda"].cpu(), device)
        else:
            torch.cuda.manual_seed(_seed_from(state["torch"].cpu()))
            reseeded.append("torch's CUDA generator")
    for i, t in enumerate(transforms):
        saved = state.get(f"transform_{i}")
        try:
            t._set_generator_state(None if saved is None else saved.cpu())
        except RuntimeError:  # another device type's state, or a user generator that has not drawn
            if saved is not None and t._generator is not None:
                t._generator.manual_seed(_seed_from(saved.cpu()))
                reseeded.append(f"{type(t).__name__}'s generator")
    if reseeded:
        warnings.warn(
            f"the checkpoint's random state was saved on another device type; {' and '.join(reseeded)} "
            "could not be restored and was seeded from it instead: the resumed run is reproducible, but "
            "its random stream differs from the run's on the original device.",
            RuntimeWarning,
            stacklevel=2,
        )


def _seed_from(state: torch.Tensor) -> int:
    """A 63-bit seed from the bytes of a saved generator state."""
    digest = hashlib.sha256(state.contiguous().view(torch.uint8).numpy().tobytes()).digest()
    return int.from_bytes(digest[:8], "little") >> 1
