"""``(obs - loc) / scale`` as TorchRL's ``ObservationNorm``, without a device read per call.

TorchRL's :class:`~torchrl.envs.transforms.ObservationNorm` keeps its ``standard_normal`` flag as a
buffer tensor and branches on it (``if self.standard_normal:``) every time it normalises, so on a GPU
every env step through it synchronises the host with the device, and the step cannot be captured in
a CUDA graph. :class:`StandardObservationNorm` is that transform fixed to its standard-normal form
(the form SHAC uses, with ``loc`` / ``scale`` the running mean and std frozen within a window): the
same buffers, specs, keys and values, and no branch on a tensor.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.utils import NestedKey
from torchrl.envs.transforms import ObservationNorm

__all__ = ["StandardObservationNorm"]


class StandardObservationNorm(ObservationNorm):
    """``out = (obs - loc) / scale`` (and its inverse), with ``loc`` and ``scale`` given.

    A drop-in for ``ObservationNorm(loc, scale, standard_normal=True, ...)``; set new statistics by
    copying into ``loc`` / ``scale`` in place.

    Args:
        loc: the mean, broadcastable to the observation.
        scale: the standard deviation, broadcastable to the observation, positive.
        in_keys: the keys to normalise.
        out_keys: where to write them (default: ``in_keys``, in place).
        eps: as TorchRL's (the floor of ``scale`` when statistics are computed by ``init_stats``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> t = StandardObservationNorm(torch.tensor([1.0, 2.0]), torch.tensor([2.0, 4.0]),
        ...                             in_keys=["observation"], out_keys=["observation_norm"])
        >>> t(TensorDict({"observation": torch.tensor([[3.0, 6.0]])}, [1]))["observation_norm"]
        tensor([[1., 1.]])
    """

    def __init__(
        self,
        loc: torch.Tensor,
        scale: torch.Tensor,
        *,
        in_keys: Sequence[NestedKey],
        out_keys: Sequence[NestedKey] | None = None,
        eps: float = 1e-6,
    ) -> None:
        super().__init__(loc=loc, scale=scale, in_keys=in_keys, out_keys=out_keys, standard_normal=True, eps=eps)

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.loc) / self.scale

    def _inv_apply_transform(self, state: torch.Tensor) -> torch.Tensor:
        return state * self.scale + self.loc
