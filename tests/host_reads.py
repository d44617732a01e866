"""Counting device-to-host reads on the CPU.

``tensor.item()``, ``bool(tensor)``, ``float(tensor)`` and ``if tensor:`` all dispatch
``aten._local_scalar_dense``; on a GPU each one synchronises the host with the device (and cannot
be captured in a CUDA graph). Counting that op on the CPU finds them without a GPU.
"""

from __future__ import annotations

import traceback

import torch
from torch.utils._python_dispatch import TorchDispatchMode


class HostReads(TorchDispatchMode):
    """Within ``with HostReads() as reads:``, ``reads.count`` is the number of device-to-host reads
    and ``reads.sites`` where they came from (the innermost frames outside torch)."""

    def __init__(self) -> None:
        super().__init__()
        self.count = 0
        self.sites: list[str] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func is torch.ops.aten._local_scalar_dense.default:
            self.count += 1
            frames = [f for f in traceback.extract_stack()[:-1] if "/torch/" not in f.filename]
            self.sites.append(" <- ".join(f"{f.filename.rsplit('/', 2)[-1]}:{f.lineno}" for f in frames[-3:][::-1]))
        return func(*args, **(kwargs or {}))
