"""Optimizers for SHAC: sharpness-aware wrappers (SAM, ASAM, LookSAM)."""

from __future__ import annotations

from .sam import ASAM, SAM, LookSAM

__all__ = ["SAM", "ASAM", "LookSAM"]
