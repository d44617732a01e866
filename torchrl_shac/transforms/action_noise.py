"""``NoisyActionTransform``: uniform action noise mixed into the executed action (the paper's robustness test).

The executed action is ``(1 - lam) * clip(a, low, high) + lam * n`` with ``n ~ U(low, high)`` drawn
from the transform's own :class:`torch.Generator`; the rollout keeps the policy's action ``a``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase, unravel_key
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite, TensorSpec
from torchrl.envs.transforms import Transform

from torchrl_shac._validation import is_real
from torchrl_shac.transforms._seeding import OwnGenerator

__all__ = ["NoisyActionTransform"]


def _validate_noise_strength(value: float | torch.Tensor) -> float | torch.Tensor:
    """``value`` as a float in ``[0, 1]`` (or a 1-D float tensor of such values, one per world), or a
    ``TypeError``/``ValueError`` naming ``noise_strength``."""
    if isinstance(value, torch.Tensor) and value.numel() != 1:
        if value.ndim != 1 or not value.dtype.is_floating_point:
            raise ValueError(
                f"noise_strength must be a float in [0, 1] or a 1-D float tensor with one value per world, got a "
                f"tensor of shape {tuple(value.shape)} and dtype {value.dtype}."
            )
        if torch.isnan(value).any() or (value < 0).any() or (value > 1).any():
            raise ValueError("noise_strength must lie in [0, 1] (0: no noise, 1: pure noise) for every world.")
        return value.detach().clone()
    if isinstance(value, torch.Tensor):
        value = value.item()
    if not is_real(value):
        raise TypeError(
            f"noise_strength must be a real number in [0, 1], got {type(value).__name__} {value!r}; "
            "pass a float such as noise_strength=0.1."
        )
    value = float(value)
    if math.isnan(value) or not 0.0 <= value <= 1.0:
        raise ValueError(
            f"noise_strength must lie in [0, 1] (0: no noise, 1: pure noise), got noise_strength={value!r}."
        )
    return value


def _as_bound(name: str, value: float | torch.Tensor) -> torch.Tensor:
    if isinstance(value, bool):
        raise TypeError(f"{name} must be a float or a tensor, got {value!r}.")
    t = torch.as_tensor(value)
    if not t.dtype.is_floating_point:
        t = t.to(torch.get_default_dtype())
    if not torch.isfinite(t).all():
        raise ValueError(f"{name} must be finite, got {name}={value!r}; the noise is U(low, high).")
    return t.detach().clone()


class NoisyActionTransform(OwnGenerator, Transform):
    """Mixes uniform noise into the action that reaches the env (``a' = (1-lam) clip(a) + lam n``).

    On the inverse (env-facing) path, every action in ``in_keys_inv`` is replaced by::

        a' = (1 - lam) * clip(a, low, high) + lam * n,    n ~ U(low, high) elementwise,

    as in the action-noise robustness test of SHAC-ASAM (``low, high = -1, 1`` there), where
    ``lam = noise_strength``. The forward path is a no-op: the rollout stores the *policy's*
    action ``a`` (TorchRL applies the inverse path to a shallow copy before the base env's step),
    so losses and replay data see what the policy chose. ``a'`` stays in ``[low, high]`` because
    it is a convex combination of two points of the box (a final clamp removes float rounding).

    * ``lam = 0`` gives exactly ``clip(a, low, high)`` and draws no noise.
    * Gradients: ``d a' / d a = (1 - lam)`` where ``low <= a <= high`` and ``0`` outside (the
      clip), so a differentiable env (SHAC) backpropagates through the noisy action.
    * Randomness comes from the transform's own :class:`torch.Generator`, because
      :meth:`TransformedEnv.set_seed` seeds only the base env. It is created lazily on the
      device of the first action it noises (the env's device) and seeded with ``seed``; call
      :meth:`set_seed` to restart the stream. Several copies built with the same seed (e.g. the
      workers of a :class:`~torchrl.envs.SerialEnv`) draw the same noise: give them different seeds
      (under ``fork`` this includes ``seed=None``, drawn once in the parent). A ``clone()`` does not
      share the generator: it restarts from the seed. The trainers save and restore this
      generator with the others (checkpoints; SHAC-ASAM's second pass sees the same noise). Note
      that ``TransformedEnv`` may hold a clone: change ``noise_strength`` through
      ``env.transform``, not through the object you passed in.
    * Specs are left unchanged. ``low``/``high`` are explicit (default ``-1, 1``, the paper's
      box) rather than read from the parent's action spec, so the transform also works without
      an env (replay buffers, ``transform.inv(td)``); when attached to an env whose ``Bounded``
      action spec has other bounds, a ``UserWarning`` says so once (pass the env's bounds).

    Args:
        noise_strength: ``lam`` in ``[0, 1]``, or a 1-D tensor with one ``lam`` per world (leading
            batch dim of the action); can be changed between episodes through the
            :attr:`noise_strength` property.

    Keyword Args:
        in_keys_inv: action key(s) to noise (default ``("action",)``). As everywhere in TorchRL,
            a ``str`` or a ``tuple`` is *one* (possibly nested) key; pass a list for several.
        out_keys_inv: the policy-facing keys the actions are read from (default: ``in_keys_inv``).
        low: lower bound of the clip box and of the noise (float or tensor broadcastable to the
            action); default ``-1.0``.
        high: upper bound (float or tensor, ``> low`` elementwise); default ``1.0``.
        generator: a :class:`torch.Generator` to draw the noise from (its device is used to
            sample; the noise is then moved to the action's device). Default: the transform's own.
        seed: seed of the generator; ``None`` draws one from torch's default RNG (so
            ``torch.manual_seed`` makes the transform reproducible). With an explicit
            ``generator``, a given seed re-seeds it and ``None`` leaves it as it is.
        executed_action_key: if set (e.g. ``"executed_action"``), the executed action ``a'`` is
            also written under this key of the ``"next"`` TensorDict of every step (and as zeros
            at reset), and registered in the observation spec; only for a single ``in_keys_inv``.

    Raises:
        ValueError: ``noise_strength`` outside ``[0, 1]`` or NaN, ``low >= high``, non-finite
            bounds, or ``executed_action_key`` with several action keys.
        TypeError: a non-numeric ``noise_strength`` or a ``generator`` that is not a
            :class:`torch.Generator`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv
        >>> from torchrl_shac.transforms import NoisyActionTransform
        >>> env = TransformedEnv(ContinuousActionVecMockEnv(), NoisyActionTransform(0.2, seed=0))
        >>> env.rollout(3)["action"].shape  # the policy's actions are stored
        torch.Size([3, 7])
        >>> env.transform.noise_strength = 0.5  # between episodes
        >>> t = NoisyActionTransform(0.0)  # lam = 0: just the clip
        >>> td = TensorDict(action=torch.tensor([[-3.0, 0.5, 2.0]]), batch_size=[1])
        >>> t.inv(td)["action"]
        tensor([[-1.0000,  0.5000,  1.0000]])
        >>> t.noise_strength = 1.0  # lam = 1: pure U(-1, 1) noise
        >>> bool(t.inv(td)["action"].abs().le(1).all())
        True
    """

    invertible = True

    def __init__(
        self,
        noise_strength: float | torch.Tensor,
        *,
        in_keys_inv: NestedKey | Sequence[NestedKey] = ("action",),
        out_keys_inv: NestedKey | Sequence[NestedKey] | None = None,
        low: float | torch.Tensor = -1.0,
        high: float | torch.Tensor = 1.0,
        generator: torch.Generator | None = None,
        seed: int | None = None,
        executed_action_key: NestedKey | None = None,
    ) -> None:
        lam = _validate_noise_strength(noise_strength)
        if isinstance(in_keys_inv, (str, tuple)):
            in_keys_inv = [in_keys_inv]
        in_keys_inv = [unravel_key(k) for k in in_keys_inv]
        if not in_keys_inv:
            raise ValueError("in_keys_inv must name at least one action key, e.g. in_keys_inv=('action',).")
        if out_keys_inv is None:
            out_keys_inv = list(in_keys_inv)
        elif isinstance(out_keys_inv, (str, tuple)):
            out_keys_inv = [out_keys_inv]
        out_keys_inv = [unravel_key(k) for k in out_keys_inv]
        if len(out_keys_inv) != len(in_keys_inv):
            raise ValueError(
                f"out_keys_inv ({out_keys_inv}) must have one key per in_keys_inv entry ({in_keys_inv})."
            )
        if executed_action_key is not None:
            if len(in_keys_inv) != 1:
                raise ValueError(
                    "executed_action_key records a single action; use one NoisyActionTransform per action key "
                    f"(got in_keys_inv={in_keys_inv})."
                )
            executed_action_key = unravel_key(executed_action_key)
            if executed_action_key in in_keys_inv or executed_action_key in out_keys_inv:
                raise ValueError(
                    f"executed_action_key={executed_action_key!r} must differ from the action keys; "
                    "use e.g. executed_action_key='executed_action'."
                )
        low_t = _as_bound("low", low)
        high_t = _as_bound("high", high)
        try:
            ok = bool((low_t < high_t).all())
        except RuntimeError as err:
            raise ValueError(
                f"low (shape {tuple(low_t.shape)}) and high (shape {tuple(high_t.shape)}) must broadcast."
            ) from err
        if not ok:
            raise ValueError(f"low must be < high elementwise, got low={low!r}, high={high!r}.")
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=in_keys_inv, out_keys_inv=out_keys_inv)
        self.register_buffer("low", low_t)
        self.register_buffer("high", high_t)
        self._noise_strength = lam
        self.executed_action_key = executed_action_key
        self._bounds_warned = False
        self._init_generator(generator, seed)

    # ------------------------------------------------------------------ public API
    @property
    def noise_strength(self) -> float | torch.Tensor:
        """``lam`` in ``[0, 1]``; assignable (validated), e.g. between evaluation episodes.

        A 1-D tensor gives each world (the leading batch dim of the action) its own ``lam``, so that
        a whole noise sweep runs as one batched rollout.
        """
        return self._noise_strength

    @noise_strength.setter
    def noise_strength(self, value: float | torch.Tensor) -> None:
        self._noise_strength = _validate_noise_strength(value)

    # ------------------------------------------------------------------ internals
    def _bounds_for(self, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        low, high = self.low, self.high
        if low.device != action.device or low.dtype != action.dtype:
            low = low.to(device=action.device, dtype=action.dtype)
            high = high.to(device=action.device, dtype=action.dtype)
        return low, high

    def _inv_apply_transform(self, action: torch.Tensor) -> torch.Tensor:
        if not action.dtype.is_floating_point:
            raise TypeError(
                f"NoisyActionTransform needs a continuous (floating-point) action, got dtype {action.dtype}."
            )
        low, high = self._bounds_for(action)
        clipped = torch.clamp(action, low, high)
        lam = self._noise_strength
        if isinstance(lam, torch.Tensor):
            if lam.shape[0] != action.shape[0]:
                raise ValueError(
                    f"a per-world noise_strength has {lam.shape[0]} entries but the action batch has "
                    f"{action.shape[0]} worlds."
                )
            lam = lam.to(device=action.device, dtype=action.dtype).view(-1, *([1] * (action.dim() - 1)))
        elif lam == 0.0:
            return clipped
        gen = self._get_generator(action.device)
        u = torch.rand(action.shape, generator=gen, device=gen.device, dtype=action.dtype)
        if u.device != action.device:
            u = u.to(action.device)
        noise = low + (high - low) * u
        return torch.clamp((1.0 - lam) * clipped + lam * noise, low, high)

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = super()._inv_call(tensordict)
        if self.executed_action_key is not None:
            executed = tensordict.get(self.in_keys_inv[0], None)
            if executed is not None:
                tensordict.set(self.executed_action_key, executed)
        return tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        # The forward path has nothing to undo: "next" carries no action.
        return next_tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self.executed_action_key is not None:
            executed = tensordict.get(self.executed_action_key, None)
            if executed is not None:
                next_tensordict.set(self.executed_action_key, executed)
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        if self.executed_action_key is not None and self.parent is not None:
            spec = self._executed_spec()
            if spec is not None:
                tensordict_reset.set(self.executed_action_key, spec.zero())
        return tensordict_reset

    def _action_leaf_spec(self) -> TensorSpec | None:
        parent = self.parent
        if parent is None:
            return None
        action_spec = parent.full_action_spec
        key = self.in_keys_inv[0]
        if key not in action_spec.keys(True, True):
            return None
        return action_spec[key]

    def _executed_spec(self) -> TensorSpec | None:
        leaf = self._action_leaf_spec()
        if leaf is None:
            return None
        low = self.low.to(device=leaf.device, dtype=leaf.dtype).expand(leaf.shape)
        high = self.high.to(device=leaf.device, dtype=leaf.dtype).expand(leaf.shape)
        return Bounded(low=low.clone(), high=high.clone(), shape=leaf.shape, dtype=leaf.dtype, device=leaf.device)

    def transform_action_spec(self, action_spec: TensorSpec) -> TensorSpec:
        # Specs are preserved; only warn (once) when the env's action box differs from [low, high].
        if self._bounds_warned:
            return action_spec
        for key in self.in_keys_inv:
            if isinstance(action_spec, Composite):
                leaf = action_spec[key] if key in action_spec.keys(True, True) else None
            else:
                leaf = action_spec
            if isinstance(leaf, Bounded) and not self._same_bounds(leaf.space.low, leaf.space.high):
                self._bounds_warned = True
                warnings.warn(
                    f"NoisyActionTransform clips and noises {key!r} in [low, high] = "
                    f"[{self.low.tolist()}, {self.high.tolist()}], but the env's action spec is bounded by "
                    f"[{leaf.space.low.tolist()}, {leaf.space.high.tolist()}]; pass low=/high= with the env's "
                    "bounds unless the other box is intended.",
                    UserWarning,
                    stacklevel=2,
                )
                break
        return action_spec

    def _same_bounds(self, env_low: torch.Tensor, env_high: torch.Tensor) -> bool:
        try:
            low = self.low.to(device=env_low.device, dtype=env_low.dtype)
            high = self.high.to(device=env_high.device, dtype=env_high.dtype)
            return bool(torch.all(env_low == low)) and bool(torch.all(env_high == high))
        except RuntimeError:  # shapes do not broadcast
            return False

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if self.executed_action_key is None:
            return observation_spec
        spec = self._executed_spec()
        if spec is None:
            raise KeyError(
                f"NoisyActionTransform(executed_action_key={self.executed_action_key!r}) could not find the action "
                f"{self.in_keys_inv[0]!r} in the parent env's action spec; check in_keys_inv."
            )
        observation_spec[self.executed_action_key] = spec
        return observation_spec

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(noise_strength={self._noise_strength!r}, in_keys_inv={self.in_keys_inv}, "
            f"low={self.low.tolist()}, high={self.high.tolist()}, executed_action_key={self.executed_action_key!r})"
        )
