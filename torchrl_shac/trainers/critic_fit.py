"""Fitting SHAC's critic: DiffRL's shuffled-minibatch regression, eager or replayed from a CUDA graph.

Each epoch the critic takes ``iterations`` passes over ``minibatches`` shuffled minibatches of the
window's states and TD(lambda) targets: 64 small optimiser steps with DiffRL's defaults. Eagerly each
step is ~50 tiny kernels and their Python, so on a GPU the fit is bound by the host, not the card.
With ``cuda_graph=True`` the whole fit (every pass and minibatch, clipping and Adam included) is
captured once in a CUDA graph and then replayed once per epoch: the data and the shuffles go into
static buffers first, the optimiser is capturable, and its learning rate is a device tensor so the
linear schedule reaches the graph.

The two paths do the same arithmetic on the same shuffles (``torch.randperm`` from the default
generator, drawn in the same order), so they agree to floating-point rounding.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDict, TensorDictBase

__all__ = ["CriticFit", "restore_optimizer_mode", "set_group_lr"]


def set_group_lr(group: dict, lr: float) -> None:
    """Set an optimiser param group's learning rate, in place when it is a tensor (a CUDA graph
    that captured the optimiser reads that tensor)."""
    if isinstance(group["lr"], torch.Tensor):
        group["lr"].fill_(lr)
    else:
        group["lr"] = lr


def restore_optimizer_mode(optimizer: torch.optim.Optimizer, *, capturable: bool) -> None:
    """After ``optimizer.load_state_dict``: put back this run's ``capturable`` flag (a checkpoint's
    param groups overwrite it), a float learning rate where the optimiser is not capturable (a
    checkpoint of a CUDA-graph run holds tensor rates, which eager foreach Adam refuses), and each
    parameter's ``step`` counter where that mode keeps it (on the parameter's device when capturable,
    on the CPU otherwise; ``load_state_dict`` placed it by the checkpoint's mode)."""
    for g in optimizer.param_groups:
        if "capturable" in g:
            g["capturable"] = capturable
        if not capturable and isinstance(g["lr"], torch.Tensor):
            g["lr"] = float(g["lr"])
        for p in g["params"]:
            step = optimizer.state.get(p, {}).get("step")
            if isinstance(step, torch.Tensor):
                device = p.device if capturable else torch.device("cpu")
                optimizer.state[p]["step"] = step.to(device=device, dtype=torch.float32)


class CriticFit:
    """The critic regression of one epoch, on the rollout's detached states and targets.

    Args:
        loss: the :class:`~torchrl_shac.objectives.SHACLoss` (its :meth:`loss_value` is the
            regression loss; its critic's ``in_keys`` and ``value_target`` key are the data read).
        optimizer: the critic optimiser over the critic's parameters (the ones clipped and, with
            ``average_gradients``, averaged). For ``cuda_graph=True`` build it with ``capturable=True``.

    Keyword Args:
        iterations: passes over the data per fit.
        minibatches: minibatches per pass (the data size must be a multiple).
        max_grad_norm: global grad-norm clip (``None``: no clipping).
        average_gradients: called with the parameters after each backward (data-parallel training);
            not supported with ``cuda_graph``.
        cuda_graph: capture the fit in a CUDA graph on its second call (the first one runs eagerly
            and is the warm-up) and replay it afterwards. CUDA only.

    A gradient entry that is not finite is zeroed before clipping (a diverged world's target must not
    poison the critic).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl_shac.objectives import SHACLoss
        >>> from torchrl_shac.trainers.critic_fit import CriticFit
        >>> actor = TensorDictModule(torch.nn.Linear(3, 1), in_keys=["observation"], out_keys=["action"])
        >>> critic = TensorDictModule(torch.nn.Linear(3, 1), in_keys=["observation"], out_keys=["state_value"])
        >>> loss = SHACLoss(actor, critic)
        >>> params = list(loss.critic_network_params.values(True, True))
        >>> fit = CriticFit(loss, torch.optim.Adam(params, lr=1e-2), iterations=2, minibatches=2, max_grad_norm=1.0)
        >>> data = TensorDict({"observation": torch.randn(8, 3), "value_target": torch.ones(8, 1)}, [8])
        >>> fit(data).shape
        torch.Size([])
    """

    def __init__(
        self,
        loss,
        optimizer: torch.optim.Optimizer,
        *,
        iterations: int,
        minibatches: int,
        max_grad_norm: float | None,
        average_gradients: Callable[[Sequence[torch.Tensor]], None] | None = None,
        cuda_graph: bool = False,
    ) -> None:
        if iterations < 1 or minibatches < 1:
            raise ValueError(f"iterations and minibatches must be >= 1, got {iterations} and {minibatches}.")
        if cuda_graph and average_gradients is not None:
            raise ValueError("cuda_graph=True cannot average gradients across processes; pass cuda_graph=False.")
        if cuda_graph and not all(g.get("capturable", False) for g in optimizer.param_groups):
            raise ValueError(
                "cuda_graph=True needs a capturable optimiser, e.g. torch.optim.Adam(..., capturable=True)."
            )
        self.loss = loss
        self.optimizer = optimizer
        self.params = [p for g in optimizer.param_groups for p in g["params"]]
        self.iterations = int(iterations)
        self.minibatches = int(minibatches)
        self.max_grad_norm = max_grad_norm
        self.average_gradients = average_gradients
        self.cuda_graph = bool(cuda_graph)
        self.keys = [*loss.critic_network.in_keys, loss.tensor_keys.value_target]
        self._calls = 0
        self._graph: torch.cuda.CUDAGraph | None = None
        self._static: dict | None = None

    def reset(self) -> None:
        """Drop the captured graph (after the optimiser's state or the parameters were replaced, e.g.
        by ``load_state_dict``); the next call re-captures it."""
        self._graph = None
        self._static = None
        self._calls = 0

    # ------------------------------------------------------------------ the arithmetic
    def _shuffles(self, n: int, device: torch.device) -> torch.Tensor:
        return torch.stack([torch.randperm(n, device=device) for _ in range(self.iterations)])

    def _fit(self, flat: dict, perms: torch.Tensor) -> torch.Tensor:
        """Every pass over ``flat`` (key -> tensor ``[n, ...]``) in the order ``perms``; returns the
        mean minibatch loss of the last pass."""
        n = perms.shape[1]
        size = n // self.minibatches
        clip = self.max_grad_norm if self.max_grad_norm is not None else float("inf")
        mean = None
        for it in range(self.iterations):
            total = None
            for b in range(self.minibatches):
                idx = perms[it, b * size:(b + 1) * size]
                batch = TensorDict({k: v[idx] for k, v in flat.items()}, batch_size=[size])
                self.optimizer.zero_grad(set_to_none=True)
                loss = self.loss.loss_value(batch)
                loss.backward()
                grads = [p.grad for p in self.params if p.grad is not None]
                for g in grads:
                    torch.nan_to_num_(g, nan=0.0, posinf=0.0, neginf=0.0)
                if self.average_gradients is not None:
                    self.average_gradients(self.params)
                torch.nn.utils.clip_grad_norm_(self.params, clip, foreach=True)
                self.optimizer.step()
                total = loss.detach() if total is None else total + loss.detach()
            mean = total / self.minibatches
        return mean

    def _inputs(self, data: TensorDictBase) -> tuple[dict, torch.Tensor]:
        """What :meth:`_fit` takes: ``data``'s critic inputs and targets flattened to ``[n, ...]``
        (key -> tensor), and this fit's shuffles (one permutation of ``n`` per pass)."""
        flat_td = data.select(*self.keys).reshape(-1)
        n = flat_td.shape[0]
        if n % self.minibatches:
            raise ValueError(f"the data's {n} samples do not split into {self.minibatches} equal minibatches.")
        flat = {k: flat_td.get(k) for k in self.keys}
        return flat, self._shuffles(n, next(iter(flat.values())).device)

    # ------------------------------------------------------------------ the call
    def __call__(self, data: TensorDictBase) -> torch.Tensor:
        """Fit the critic on ``data`` (a detached rollout holding the critic's inputs and
        ``value_target``); returns the mean minibatch loss of the last pass (a 0-dim tensor, not
        synchronised)."""
        flat, perms = self._inputs(data)
        n, device = perms.shape[1], perms.device
        self._calls += 1
        if not self.cuda_graph or device.type != "cuda":
            return self._fit(flat, perms)
        if self._graph is None and self._calls == 1:
            return self._warm_up(flat, perms)
        if self._graph is None or self._static["n"] != n:
            self._capture(flat, perms)
        s = self._static
        for k, v in flat.items():
            s["flat"][k].copy_(v)
        s["perms"].copy_(perms)
        self._graph.replay()
        return s["out"].clone()

    def _warm_up(self, flat: dict, perms: torch.Tensor) -> torch.Tensor:
        """The first fit, eagerly on a side stream (as CUDA-graph capture wants: lazy initialisations
        such as the optimiser's state and library handles happen here, not during capture)."""
        self._tensor_lrs()
        side = torch.cuda.Stream(device=perms.device)
        side.wait_stream(torch.cuda.current_stream(perms.device))
        with torch.cuda.stream(side):
            out = self._fit(flat, perms)
        torch.cuda.current_stream(perms.device).wait_stream(side)
        return out

    def _tensor_lrs(self) -> None:
        for g in self.optimizer.param_groups:
            if not isinstance(g["lr"], torch.Tensor):
                g["lr"] = torch.tensor(float(g["lr"]), device=self.params[0].device)

    def _capture(self, flat: dict, perms: torch.Tensor) -> None:
        self._tensor_lrs()
        static = {"n": perms.shape[1], "flat": {k: v.clone() for k, v in flat.items()}, "perms": perms.clone()}
        torch.cuda.synchronize(perms.device)
        graph = torch.cuda.CUDAGraph()
        self.optimizer.zero_grad(set_to_none=True)
        with torch.cuda.graph(graph):
            static["out"] = self._fit(static["flat"], static["perms"])
        self._graph, self._static = graph, static
