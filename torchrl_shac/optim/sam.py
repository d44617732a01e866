"""Sharpness-aware minimisation: SAM, ASAM and the cheaper LookSAM.

All three wrap a *base* optimizer (e.g. :class:`torch.optim.Adam`) and share its
``param_groups``. One sharpness-aware step, with ``g = grad L(theta)`` already in
``p.grad``::

    T     = diag(|theta| + eta)  if adaptive (ASAM)  else  I  (SAM)
    eps   = rho * T^2 g / (||T g||_2 + 1e-12)    # global norm over all groups
    theta <- theta + eps                         # first_step()
    g_s   = grad L(theta + eps)                  # user: forward + backward
    theta <- restore; base_optimizer.step()      # second_step(), uses g_s

With an SGD base this is ``theta' = theta - lr * (g_s + weight_decay * theta)``:
weight decay (and momentum, Adam moments, ...) act on the update only.

References: Foret et al., ICLR 2021 (SAM); Kwon et al., ICML 2021 (ASAM);
Liu et al., CVPR 2022 (LookSAM); API after https://github.com/davda54/sam.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import torch
from torch import Tensor

from torchrl_shac._validation import is_int

__all__ = ["SAM", "ASAM", "LookSAM"]

_TINY = 1e-12


def _check_nonneg(name: str, value: float, hint: str) -> None:
    if not value >= 0:  # also rejects NaN
        raise ValueError(f"{name} must be >= 0, got {name}={value!r}; {hint}")


def _global_norm(tensors: list[Tensor]) -> Tensor:
    dev = tensors[0].device
    return torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(t).to(dev) for t in tensors]))


def _global_dot(a: list[Tensor], b: list[Tensor]) -> Tensor:
    dev = a[0].device
    return torch.stack([(x * y).sum().to(dev) for x, y in zip(a, b, strict=True)]).sum()


class SAM(torch.optim.Optimizer):
    """Sharpness-aware wrapper around a base optimizer (SAM, or ASAM with ``adaptive=True``).

    Each param group may override ``rho``, ``adaptive`` and ``eta``. The norm
    ``||T g||`` is always global (over all groups, each with its own ``T``) and
    each group scales its ``eps`` with its own ``rho``.

    Under ASAM with ``eta=0`` a parameter entry that is exactly 0 (e.g. a
    zero-initialised bias) has ``T = 0`` and is *never* perturbed; use
    ``eta > 0`` to perturb it.

    Learning-rate schedulers work when attached to ``opt.base_optimizer`` (or to
    ``opt`` itself: the param groups are the same dicts; with the two-step API
    torch then warns once that ``opt.step()`` was not called, which is harmless).

    Args:
        params: Parameters or param-group dicts, as for any torch optimizer.
        base_optimizer: Optimizer *class*, built as
            ``base_optimizer(self.param_groups, **base_kwargs)``.
        rho: Perturbation radius (>= 0). ``rho=0`` recovers the base optimizer.
        adaptive: Use ASAM's scale-invariant ``T = diag(|theta| + eta)``.
        eta: ASAM offset (>= 0); ignored when ``adaptive=False``.
        **base_kwargs: Passed to ``base_optimizer`` (``lr``, ``weight_decay``, ...).

    Attributes:
        last_perturbation_norm: ``||eps||_2`` of the last :meth:`first_step`
            (0-dim tensor, for logging; ``None`` before the first call).

    Example:
        >>> import torch
        >>> from torchrl_shac.optim import SAM
        >>> model = torch.nn.Linear(3, 1)
        >>> opt = SAM(model.parameters(), torch.optim.SGD, rho=0.05, lr=0.1)
        >>> def closure():
        ...     loss = model(torch.ones(4, 3)).pow(2).mean()
        ...     loss.backward()
        ...     return loss
        >>> loss = closure()          # first gradient, at theta
        >>> loss = opt.step(closure)  # perturb, gradient at theta + eps, restore, descend
        >>> round(float(opt.last_perturbation_norm), 6)
        0.05
    """

    def __init__(
        self,
        params: Iterable[Tensor] | Iterable[dict[str, Any]],
        base_optimizer: type[torch.optim.Optimizer],
        *,
        rho: float = 0.05,
        adaptive: bool = False,
        eta: float = 0.0,
        **base_kwargs: Any,
    ) -> None:
        defaults = dict(rho=rho, adaptive=adaptive, eta=eta, **base_kwargs)
        super().__init__(params, defaults)
        self.base_optimizer = base_optimizer(self.param_groups, **base_kwargs)
        self.param_groups = self.base_optimizer.param_groups  # same list, same dicts
        self.defaults.update(self.base_optimizer.defaults)
        self.last_perturbation_norm: Tensor | None = None

    def add_param_group(self, param_group: dict[str, Any]) -> None:
        """Validates ``rho``/``eta`` and adds the group (to the base optimizer, once built)."""
        _check_nonneg("rho", param_group.get("rho", self.defaults["rho"]), "use a radius such as rho=0.05")
        _check_nonneg("eta", param_group.get("eta", self.defaults["eta"]), "use eta=0.0 or e.g. eta=0.01")
        if hasattr(self, "base_optimizer"):
            for key in ("rho", "adaptive", "eta"):
                param_group.setdefault(key, self.defaults[key])
            self.base_optimizer.add_param_group(param_group)
        else:
            super().add_param_group(param_group)

    def _with_grad(self) -> list[tuple[dict[str, Any], Tensor]]:
        return [(g, p) for g in self.param_groups for p in g["params"] if p.grad is not None]

    @torch.no_grad()
    def first_step(self, zero_grad: bool = False) -> Tensor:
        """Moves to ``theta + eps`` (saving ``theta``) and returns ``||eps||_2``.

        Raises:
            RuntimeError: If no parameter has a gradient, or if the parameters are still perturbed
                by an earlier ``first_step()`` (its ``theta`` would be lost).
        """
        if self._perturbed():
            raise RuntimeError(
                f"{type(self).__name__}.first_step() called while an earlier first_step() is still applied: "
                "call second_step() (update) or restore() (drop it) first."
            )
        pairs = self._with_grad()
        if not pairs:
            raise RuntimeError(
                f"{type(self).__name__}.first_step() found no gradients: call loss.backward() "
                "at the current parameters before first_step() or step(closure)."
            )
        scales = [p.abs() + g["eta"] if g["adaptive"] else None for g, p in pairs]
        grad_norm = _global_norm([p.grad if t is None else t * p.grad for (_, p), t in zip(pairs, scales, strict=True)])
        eps_list = []
        for (group, p), t in zip(pairs, scales, strict=True):
            eps = p.grad * (group["rho"] / (grad_norm.to(p.device) + _TINY))
            if t is not None:
                eps = eps * t.square()
            self.state[p]["old_p"] = p.clone()
            p.add_(eps)
            eps_list.append(eps)
        self.last_perturbation_norm = _global_norm(eps_list)
        if zero_grad:
            self.zero_grad()
        return self.last_perturbation_norm

    @torch.no_grad()
    def second_step(self, zero_grad: bool = False) -> None:
        """Restores ``theta`` and runs the base step with the gradient at ``theta + eps``.

        Raises:
            RuntimeError: If :meth:`first_step` was not called first.
        """
        self._restore("second_step")
        self.base_optimizer.step()
        if zero_grad:
            self.zero_grad()

    @torch.no_grad()
    def restore(self) -> None:
        """Returns to ``theta`` without a base step, e.g. to drop a gradient at ``theta + eps``
        that is not finite (the base optimizer's state is untouched).

        Raises:
            RuntimeError: If :meth:`first_step` was not called first.
        """
        self._restore("restore")

    def _perturbed(self) -> list[Tensor]:
        """The parameters moved by a :meth:`first_step` not yet undone (they hold ``old_p``)."""
        return [p for g in self.param_groups for p in g["params"] if "old_p" in self.state.get(p, {})]

    def _restore(self, caller: str) -> None:
        perturbed = self._perturbed()
        if not perturbed:
            raise RuntimeError(f"{type(self).__name__}.{caller}() called without a preceding first_step().")
        for p in perturbed:
            p.copy_(self.state[p].pop("old_p"))

    @torch.no_grad()
    def step(self, closure: Callable[[], Any] | None = None) -> Any:  # type: ignore[override]
        """Full step: ``first_step(zero_grad=True)``, ``closure()``, ``second_step()``.

        Args:
            closure: Re-evaluates the loss *and calls backward()*; run under
                ``torch.enable_grad()``. The gradient at ``theta`` must already be
                in ``p.grad`` when ``step`` is called.

        Returns:
            The closure's return value (the loss at ``theta + eps``).

        If the closure raises, the parameters are restored to ``theta`` (no update) before the
        exception propagates.
        """
        closure = self._require_closure(closure)
        self.first_step(zero_grad=True)
        try:
            loss = closure()
        except BaseException:
            self.restore()
            raise
        self.second_step()
        return loss

    def _require_closure(self, closure: Callable[[], Any] | None) -> Callable[[], Any]:
        if closure is None:
            raise ValueError(
                f"{type(self).__name__}.step() requires `closure` (a callable doing forward + backward "
                "and returning the loss); or call first_step()/second_step() yourself."
            )
        return torch.enable_grad()(closure)

    def state_dict(self) -> dict[str, Any]:
        """Wrapper state plus the base optimizer's (e.g. Adam moments)."""
        return {"sam": super().state_dict(), "base_optimizer": self.base_optimizer.state_dict()}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Inverse of :meth:`state_dict`; param groups stay shared with the base optimizer."""
        super().load_state_dict(state_dict["sam"])
        self.base_optimizer.load_state_dict(state_dict["base_optimizer"])
        self.param_groups = self.base_optimizer.param_groups

    def __repr__(self) -> str:
        return f"{type(self).__name__}(base_optimizer={self.base_optimizer!r})"


class ASAM(SAM):
    """Adaptive SAM (Kwon et al., 2021): :class:`SAM` with ``adaptive=True``.

    ``rho`` keeps SAM's default 0.05; the paper uses larger radii (0.5-2.0 on
    image classification) since ``eps`` scales with ``|theta|``, so tune it.
    ``eta`` defaults to 0.01 as in the official ASAM code (not 0.0 as in
    davda54/sam): ``T`` is then invertible and zero-valued parameters (zero
    biases, zero-initialised output layers) are still perturbed.

    Args:
        params: Parameters or param-group dicts.
        base_optimizer: Optimizer class.
        rho: Perturbation radius (>= 0).
        eta: Offset in ``T = diag(|theta| + eta)`` (>= 0).
        **base_kwargs: Passed to ``base_optimizer``.
    """

    def __init__(
        self,
        params: Iterable[Tensor] | Iterable[dict[str, Any]],
        base_optimizer: type[torch.optim.Optimizer],
        *,
        rho: float = 0.05,
        eta: float = 0.01,
        **base_kwargs: Any,
    ) -> None:
        super().__init__(params, base_optimizer, rho=rho, adaptive=True, eta=eta, **base_kwargs)


class LookSAM(SAM):
    """LookSAM (Liu et al., 2022): the SAM/ASAM second pass only every ``k``-th step.

    On ascent steps (``needs_ascent()``; steps 0, k, 2k, ...) it does a full
    SAM/ASAM step and stores the part of ``g_s`` orthogonal to ``g``::

        g_v = g_s - (g_s . g / ||g||^2) g

    On the other steps :meth:`reuse_step` replaces ``p.grad`` (in place) by
    ``g + alpha * (||g|| / ||g_v||) * g_v`` and runs the base step, with no
    second forward/backward. Dot products and norms are global over all params.
    With ``k=1`` it is exactly SAM/ASAM.

    Args:
        params: Parameters or param-group dicts.
        base_optimizer: Optimizer class.
        rho: Perturbation radius (>= 0).
        adaptive: ASAM perturbation.
        eta: ASAM offset (>= 0).
        k: Ascent period (int >= 1).
        alpha: Weight of the reused direction (>= 0).
        **base_kwargs: Passed to ``base_optimizer``.

    Attributes:
        num_steps: Number of completed steps (ascent or reuse).

    Example:
        >>> import torch
        >>> from torchrl_shac.optim import LookSAM
        >>> model = torch.nn.Linear(3, 1)
        >>> opt = LookSAM(model.parameters(), torch.optim.SGD, k=2, lr=0.1)
        >>> def closure():
        ...     loss = model(torch.ones(4, 3)).pow(2).mean()
        ...     loss.backward()
        ...     return loss
        >>> calls = []
        >>> for _ in range(4):
        ...     calls.append(opt.needs_ascent())
        ...     opt.zero_grad()
        ...     loss = closure()          # gradient at theta, every step
        ...     loss = opt.step(closure)  # closure re-run only on ascent steps
        >>> calls
        [True, False, True, False]
    """

    def __init__(
        self,
        params: Iterable[Tensor] | Iterable[dict[str, Any]],
        base_optimizer: type[torch.optim.Optimizer],
        *,
        rho: float = 0.05,
        adaptive: bool = False,
        eta: float = 0.0,
        k: int = 5,
        alpha: float = 0.7,
        **base_kwargs: Any,
    ) -> None:
        if not is_int(k) or k < 1:
            raise ValueError(f"k must be an int >= 1, got k={k!r}; k=1 is plain SAM/ASAM, e.g. use k=5.")
        _check_nonneg("alpha", alpha, "use e.g. alpha=0.7")
        super().__init__(params, base_optimizer, rho=rho, adaptive=adaptive, eta=eta, **base_kwargs)
        self.k, self.alpha, self.num_steps = k, alpha, 0

    def needs_ascent(self) -> bool:
        """True when this step must do the full two-pass SAM/ASAM step."""
        return self.num_steps % self.k == 0

    @torch.no_grad()
    def first_step(self, zero_grad: bool = False) -> Tensor:
        """As :meth:`SAM.first_step`, also keeping ``g`` for the projection."""
        for _, p in self._with_grad():
            self.state[p]["g"] = p.grad.clone()
        return super().first_step(zero_grad)

    @torch.no_grad()
    def second_step(self, zero_grad: bool = False) -> None:
        """Stores ``g_v`` from ``g`` and ``g_s = p.grad``, then as :meth:`SAM.second_step`."""
        params = (p for g in self.param_groups for p in g["params"])
        stored = [(p, self.state[p].pop("g")) for p in params if "g" in self.state.get(p, {})]
        pairs = [(p, g) for p, g in stored if p.grad is not None]
        if pairs:
            gs, g_s = [g for _, g in pairs], [p.grad for p, _ in pairs]
            coef = _global_dot(g_s, gs) / (_global_dot(gs, gs) + _TINY)
            for (p, g), s in zip(pairs, g_s, strict=True):
                self.state[p]["g_v"] = s - coef.to(p.device) * g
        super().second_step(zero_grad)
        self.num_steps += 1

    @torch.no_grad()
    def restore(self) -> None:
        """As :meth:`SAM.restore`; the step is not counted, so the next step is an ascent step again."""
        for g in self.param_groups:
            for p in g["params"]:
                self.state.get(p, {}).pop("g", None)
        super().restore()

    @torch.no_grad()
    def reuse_step(self, zero_grad: bool = False) -> None:
        """Cheap step: ``p.grad <- g + alpha * ||g|| / ||g_v|| * g_v``, then the base step.

        Raises:
            RuntimeError: On an ascent step, or if no parameter has a gradient.
        """
        if self.needs_ascent():
            raise RuntimeError(
                f"LookSAM step {self.num_steps} is an ascent step (k={self.k}): use step(closure) "
                "or first_step()/second_step(); reuse_step() only when needs_ascent() is False."
            )
        if not self._with_grad():
            raise RuntimeError("LookSAM.reuse_step() found no gradients: call loss.backward() first.")
        ps = [p for _, p in self._with_grad() if "g_v" in self.state.get(p, {})]
        if ps:
            g_v = [self.state[p]["g_v"] for p in ps]
            scale = self.alpha * _global_norm([p.grad for p in ps]) / (_global_norm(g_v) + _TINY)
            for p, v in zip(ps, g_v, strict=True):
                p.grad.add_(v * scale.to(p.device))
        self.base_optimizer.step()
        self.num_steps += 1
        if zero_grad:
            self.zero_grad()

    @torch.no_grad()
    def step(self, closure: Callable[[], Any] | None = None) -> Any:  # type: ignore[override]
        """Ascent step via :meth:`SAM.step` or :meth:`reuse_step` (closure not called).

        Returns:
            The closure's loss on ascent steps, ``None`` on reuse steps.
        """
        closure = self._require_closure(closure)
        if self.needs_ascent():
            return super().step(closure)
        self.reuse_step()
        return None

    def state_dict(self) -> dict[str, Any]:
        """As :meth:`SAM.state_dict`, plus ``num_steps`` (``g_v`` is per-param state)."""
        return {**super().state_dict(), "num_steps": self.num_steps}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Inverse of :meth:`state_dict`."""
        super().load_state_dict(state_dict)
        self.num_steps = int(state_dict["num_steps"])
