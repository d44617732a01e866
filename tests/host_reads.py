"""Counting device-to-host reads on the CPU.

``tensor.item()``, ``bool(tensor)``, ``float(tensor)`` and ``if tensor:`` all dispatch
``aten._local_scalar_dense``; on a GPU each one synchronises the host with the device (and cannot
be captured in a CUDA graph). Counting that op on the CPU finds them without a GPU. Likewise
``torch.tensor(data)`` and ``torch.as_tensor(python_value)`` dispatch ``aten.lift_fresh``: a tensor
built from host data, i.e. an upload to the GPU there, which a CUDA graph cannot capture either
(those of one element, e.g. ``t[i] = 1.0``, are exempt: torch passes a CPU scalar to a kernel as an
argument, no copy).
"""

from __future__ import annotations

import traceback

import torch
from torch.utils._python_dispatch import TorchDispatchMode


class HostReads(TorchDispatchMode):
    """Within ``with HostReads() as reads:``, ``reads.count`` is the number of device-to-host reads
    and ``reads.sites`` where they came from (the innermost frames outside torch);
    ``reads.uploads`` and ``reads.upload_sites`` the same for tensors built from host data."""

    def __init__(self) -> None:
        super().__init__()
        self.count = 0
        self.sites: list[str] = []
        self.uploads = 0
        self.upload_sites: list[str] = []

    @staticmethod
    def _site() -> str:
        frames = [f for f in traceback.extract_stack()[:-2] if "/torch/" not in f.filename]
        return " <- ".join(f"{f.filename.rsplit('/', 2)[-1]}:{f.lineno}" for f in frames[-3:][::-1])

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func is torch.ops.aten._local_scalar_dense.default:
            self.count += 1
            self.sites.append(self._site())
        out = func(*args, **(kwargs or {}))
        if func is torch.ops.aten.lift_fresh.default and out.numel() > 1:
            self.uploads += 1
            self.upload_sites.append(self._site())
        return out
