"""A batched TorchRL env (e.g. a :class:`~torchrl_shac.envs.WarpEnv`) as a Gymnasium ``VectorEnv``.

:class:`WarpVectorEnv` wraps an env of batch size ``[num_envs]``: one call of :meth:`~WarpVectorEnv.step`
is one batched ``env.step`` of all worlds, so the adapter is as fast as the TorchRL env (no per-world
Python loop). It follows the ``gymnasium.vector.VectorEnv`` API of Gymnasium 1.x:

* ``reset(seed=, options=)`` returns ``(obs, info)``, ``step(actions)`` returns
  ``(obs, reward, terminated, truncated, info)``, batched along the first axis; Box spaces
  (``single_observation_space``, ``single_action_space`` and the batched ``observation_space``,
  ``action_space``).
* Autoreset: ``metadata["autoreset_mode"]`` says which :class:`gymnasium.vector.AutoresetMode` the
  env follows, exactly as Gymnasium's ``SyncVectorEnv`` does (see https://farama.org/Vector-Autoreset-Mode):

  - ``NEXT_STEP`` (default): the step on which a world terminates or truncates returns its last
    observation; the *next* ``step`` ignores that world's action, resets it and returns its first
    observation with ``reward = 0``, ``terminated = truncated = False``.
  - ``SAME_STEP``: the ending step already returns the first observation of the next episode;
    the last one is in ``info["final_obs"]`` (an object array, ``None`` for the other worlds, with
    the mask ``info["_final_obs"]``); ``info["final_info"]`` is ``{}`` with the mask
    ``info["_final_info"]``, as Gymnasium's ``SyncVectorEnv`` returns for envs without infos (the
    ending step's ``info["nonfinite"]`` stays at the top level).
  - ``DISABLED``: nothing is reset automatically; call ``reset(options={"reset_mask": mask})``.
    Stepping a world that ended and was not reset raises ``RuntimeError``.

* Arrays: ``array_type="numpy"`` (default) returns NumPy arrays on the host; ``"torch"`` returns
  torch tensors on the env's device (no host copy, for GPU training loops). Observations and
  rewards are float32, ``terminated``/``truncated`` bool; actions may be NumPy arrays, torch
  tensors or nested lists of shape ``action_space.shape``. ``info`` holds NumPy arrays in both
  cases, and ``info["nonfinite"]`` (with ``info["_nonfinite"]``) flags worlds that the Warp env's
  non-finite guard reset.
* Seeding: ``reset(seed=s)`` re-seeds the env's generator (one generator for all worlds, so
  ``seed`` is one int); ``reset()`` goes on with the stream.
* Physics parameters: ``reset(options={"params": {"gravity": 9.0}})`` sets
  ``("params", name)`` of the worlds being reset (a float or one value per world); worlds keep
  their parameters through autoresets.
* Gradients: the adapter runs under ``torch.no_grad()``; use the TorchRL env directly to
  differentiate through ``env.step``.

:func:`make_vector_env` and :func:`make_gym_env` are the entry points behind the Gymnasium ids
(``gymnasium.make_vec`` and ``gymnasium.make``); :class:`WarpGymEnv` is the one-world
``gymnasium.Env``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, TensorSpec
from torchrl.envs import EnvBase
from torchrl.envs.utils import step_mdp

from torchrl_shac._validation import is_integral

__all__ = ["WarpVectorEnv", "WarpGymEnv", "make_vector_env", "make_gym_env"]

_ARRAY_TYPES = ("numpy", "torch")
_RESET_OPTIONS = ("reset_mask", "params")


def _parse_array_type(array_type: str) -> str:
    if array_type not in _ARRAY_TYPES:
        raise ValueError(f"array_type must be one of {_ARRAY_TYPES}, got array_type={array_type!r}.")
    return array_type


def _parse_autoreset_mode(mode: AutoresetMode | str) -> AutoresetMode:
    if isinstance(mode, AutoresetMode):
        return mode
    if isinstance(mode, str):
        for m in AutoresetMode:
            if mode in (m.value, m.name) or mode.lower() in (m.value.lower(), m.name.lower()):
                return m
    raise ValueError(
        f"autoreset_mode must be a gymnasium.vector.AutoresetMode or one of "
        f"{[m.value for m in AutoresetMode]}, got autoreset_mode={mode!r}."
    )


def _numpy_dtype(dtype: torch.dtype) -> np.dtype:
    return torch.empty((), dtype=dtype).numpy().dtype


def _single_box(spec: TensorSpec, what: str) -> spaces.Box:
    """The Box of one world of a TorchRL leaf spec of shape ``[num_envs, *shape]``."""
    if len(spec.shape) < 2:
        raise ValueError(
            f"the {what} spec must have shape [num_envs, dim, ...], got {tuple(spec.shape)}; wrap envs with a "
            "flat vector observation/action."
        )
    if not spec.dtype.is_floating_point:
        raise ValueError(f"the {what} spec must be continuous (floating point), got dtype {spec.dtype}.")
    shape = tuple(spec.shape[1:])
    dtype = _numpy_dtype(spec.dtype)
    if isinstance(spec, Bounded):
        low = spec.space.low[0].detach().cpu().numpy().astype(dtype)
        high = spec.space.high[0].detach().cpu().numpy().astype(dtype)
        return spaces.Box(low=low, high=high, shape=shape, dtype=dtype)
    return spaces.Box(low=-np.inf, high=np.inf, shape=shape, dtype=dtype)


def _check_seed(seed: object) -> int | None:
    if seed is None:
        return None
    if not is_integral(seed):
        raise TypeError(
            f"seed must be an int or None, got {seed!r}: all worlds share one generator, so a list of "
            "per-world seeds is not supported."
        )
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got seed={seed}.")
    return int(seed)


class WarpVectorEnv(VectorEnv):
    """A batched TorchRL env as a ``gymnasium.vector.VectorEnv`` (see the module docs for the semantics).

    Args:
        env: a TorchRL env with ``batch_size=[num_envs]``, a continuous action of shape
            ``[num_envs, action_dim]`` and an observation of shape ``[num_envs, obs_dim]``: a
            :class:`~torchrl_shac.envs.WarpEnv`, possibly inside a ``TransformedEnv`` (e.g. with
            :class:`~torchrl_shac.transforms.NoisyActionTransform`). It must support partial
            resets (a ``"_reset"`` mask), as every TorchRL batched env does.

    Keyword Args:
        array_type: ``"numpy"`` (host arrays) or ``"torch"`` (tensors on the env's device).
        autoreset_mode: a :class:`gymnasium.vector.AutoresetMode` (or its value, e.g.
            ``"SameStep"``); default ``NEXT_STEP``, Gymnasium's default.
        observation_key: the TensorDict key of the observation (default ``"observation"``).
        action_key: the TensorDict key of the action (default ``"action"``).

    Attributes:
        env: the wrapped TorchRL env.
        device: its device (where ``array_type="torch"`` tensors live).
        autoreset_mode: the autoreset mode, also in ``metadata["autoreset_mode"]``.

    Raises:
        TypeError: ``env`` is not a TorchRL ``EnvBase``.
        ValueError: a batch size that is not one-dimensional, missing or non-continuous
            observation/action specs, or a bad ``array_type``/``autoreset_mode``.

    Examples:
        >>> import numpy as np
        >>> from torchrl_shac.envs import make_env
        >>> from torchrl_shac.gym import WarpVectorEnv
        >>> envs = WarpVectorEnv(make_env("cartpole_swingup", num_envs=3, episode_length=2, seed=0))
        >>> obs, info = envs.reset(seed=0)
        >>> actions = np.zeros(envs.action_space.shape, dtype=np.float32)
        >>> for _ in range(3):
        ...     obs, reward, terminated, truncated, info = envs.step(actions)
        ...     print(truncated, reward.round(2).tolist() == [0.0] * 3)
        [False False False] False
        [ True  True  True] False
        [False False False] True
    """

    def __init__(
        self,
        env: EnvBase,
        *,
        array_type: str = "numpy",
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        observation_key: str = "observation",
        action_key: str = "action",
    ) -> None:
        if not isinstance(env, EnvBase):
            raise TypeError(f"env must be a TorchRL EnvBase (e.g. make_env(...)), got {type(env).__name__}.")
        if len(env.batch_size) != 1:
            raise ValueError(
                f"env must have a one-dimensional batch_size [num_envs], got batch_size={list(env.batch_size)}."
            )
        self.env = env
        self.array_type = _parse_array_type(array_type)
        self.autoreset_mode = _parse_autoreset_mode(autoreset_mode)
        self.observation_key = observation_key
        self.action_key = action_key
        self.num_envs = int(env.batch_size[0])
        self.device = torch.device(env.device) if env.device is not None else torch.device("cpu")
        obs_specs = env.observation_spec
        if observation_key not in obs_specs.keys(True, True):
            raise ValueError(
                f"observation_key={observation_key!r} is not in the env's observation spec "
                f"(keys: {list(obs_specs.keys(True, True))})."
            )
        act_specs = env.full_action_spec
        if action_key not in act_specs.keys(True, True):
            raise ValueError(
                f"action_key={action_key!r} is not in the env's action spec (keys: {list(act_specs.keys(True, True))})."
            )
        self._reward_key = env.reward_key
        self.single_observation_space = _single_box(obs_specs[observation_key], "observation")
        self.single_action_space = _single_box(act_specs[action_key], "action")
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._action_dtype = act_specs[action_key].dtype
        self.metadata = {"autoreset_mode": self.autoreset_mode, "render_modes": []}
        self.render_mode = None
        self._td: TensorDictBase | None = None
        self._autoreset = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)

    # ------------------------------------------------------------------ Gymnasium API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray | torch.Tensor, dict[str, Any]]:
        """Reset all worlds (or those of ``options["reset_mask"]``) and return ``(obs, info)``.

        Args:
            seed: re-seed the env's generator first (one int for all worlds).
            options: ``{"reset_mask": bool array [num_envs]}`` resets only those worlds (the
                others keep their state and observation); ``{"params": {name: value}}`` sets the
                physics parameters of the worlds being reset (a float or ``num_envs`` values).

        Raises:
            TypeError: a non-int ``seed`` or a ``reset_mask`` that is not a bool array.
            ValueError: unknown ``options`` keys or a ``reset_mask`` of the wrong shape or all False.
            RuntimeError: a masked reset before any full reset.
        """
        seed = _check_seed(seed)
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(_RESET_OPTIONS))
        if unknown:
            raise ValueError(f"options: unknown keys {unknown}; accepted keys are {list(_RESET_OPTIONS)}.")
        if seed is not None:
            self.env.set_seed(seed)
        with torch.no_grad():
            if options.get("reset_mask") is None:
                params = self._params_option(options.get("params"), None)
                td_in = None
                if params:
                    td_in = TensorDict({("params", k): v for k, v in params.items()}, batch_size=self.env.batch_size,
                                       device=self.env.device)
                td = self.env.reset(td_in)
                self._autoreset = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
            else:
                if self._td is None:
                    raise RuntimeError("reset(options={'reset_mask': ...}) needs a full reset() first.")
                mask = self._reset_mask(options["reset_mask"])
                td = self._partial_reset(self._td, mask, self._params_option(options.get("params"), mask))
                self._autoreset = self._autoreset & ~mask
        self._td = td
        return self._out(td.get(self.observation_key)), {}

    def step(
        self, actions: np.ndarray | torch.Tensor
    ) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        """Step every world with ``actions`` (shape ``action_space.shape``), autoresetting as declared.

        Returns:
            ``(obs, reward, terminated, truncated, info)``, each batched over the worlds.

        Raises:
            RuntimeError: ``step`` before ``reset``, or (``DISABLED`` mode) stepping a world that
                ended and was not reset.
            ValueError: ``actions`` of the wrong shape.
        """
        if self._td is None:
            raise RuntimeError("call reset() before step().")
        action = self._action(actions)
        n = self.num_envs
        with torch.no_grad():
            td = self._td
            restarting = None
            if bool(self._autoreset.any()):
                if self.autoreset_mode is AutoresetMode.NEXT_STEP:
                    restarting = self._autoreset
                    td = self._partial_reset(td, restarting)
                elif self.autoreset_mode is AutoresetMode.DISABLED:
                    worlds = torch.nonzero(self._autoreset).flatten().tolist()
                    raise RuntimeError(
                        f"worlds {worlds} ended and were not reset (autoreset_mode=DISABLED); call "
                        "reset(options={'reset_mask': mask}) first."
                    )
            td_in = td.clone(False)
            td_in.set(self.action_key, action)
            out = self.env.step(td_in)
            nxt = out.get("next")
            reward = nxt.get(self._reward_key).reshape(n).to(torch.float32)
            terminated = nxt.get("terminated").reshape(n).to(torch.bool)
            truncated = nxt.get("truncated").reshape(n).to(torch.bool)
            nonfinite = nxt.get(("info", "nonfinite"), None)
            carried = step_mdp(out, keep_other=True, exclude_reward=True, exclude_action=True)
            if restarting is not None:
                # NEXT_STEP: the worlds that ended last step are not stepped; they show their reset
                keys = [k for k in carried.keys(True, True) if k in td.keys(True, True)]
                carried = td.select(*keys).where(restarting, carried.select(*keys))
                reward = torch.where(restarting, torch.zeros_like(reward), reward)
                terminated = terminated & ~restarting
                truncated = truncated & ~restarting
                if nonfinite is not None:
                    nonfinite = nonfinite.reshape(n) & ~restarting
            info: dict[str, Any] = {}
            if nonfinite is not None:
                nonfinite = nonfinite.reshape(n)
                if bool(nonfinite.any()):
                    flags = nonfinite.cpu().numpy().copy()
                    info["nonfinite"], info["_nonfinite"] = flags, flags.copy()
            ended = terminated | truncated
            obs = carried.get(self.observation_key)
            if self.autoreset_mode is AutoresetMode.SAME_STEP and bool(ended.any()):
                final = self._out(obs)
                mask = ended.cpu().numpy()
                final_obs = np.full(n, None, dtype=object)
                for i in np.flatnonzero(mask):
                    final_obs[i] = final[i]
                info["final_obs"], info["_final_obs"] = final_obs, mask.copy()
                info["final_info"], info["_final_info"] = {}, mask.copy()
                carried = self._partial_reset(carried, ended)
                obs = carried.get(self.observation_key)
                ended = torch.zeros_like(ended)
            self._autoreset = ended
            self._td = carried
        return self._out(obs), self._out(reward), self._out(terminated), self._out(truncated), info

    def close_extras(self, **kwargs: Any) -> None:
        """Close the wrapped TorchRL env."""
        if not getattr(self.env, "is_closed", False):
            self.env.close()

    @property
    def torchrl_env(self) -> EnvBase:
        """The wrapped TorchRL env."""
        return self.env

    @property
    def tensordict(self) -> TensorDictBase | None:
        """The TensorDict the next :meth:`step` starts from (state, ``("params", name)``, ...).

        ``None`` before the first :meth:`reset`. Read-only use: it is the adapter's own state. With
        ``NEXT_STEP``, the worlds that just ended still hold their last state here; they are reset
        by the next :meth:`step`.
        """
        return self._td

    # ------------------------------------------------------------------ helpers
    def _out(self, t: torch.Tensor) -> np.ndarray | torch.Tensor:
        t = t.detach()
        if self.array_type == "torch":
            return t.clone()
        return t.to("cpu", copy=True).numpy()

    def _action(self, actions: Any) -> torch.Tensor:
        if isinstance(actions, torch.Tensor):
            a = actions.detach().to(device=self.device, dtype=self._action_dtype)
        else:
            try:
                a = torch.as_tensor(np.asarray(actions, dtype=_numpy_dtype(self._action_dtype)), device=self.device)
            except (TypeError, ValueError) as err:
                raise ValueError(
                    f"actions must be an array of shape {self.action_space.shape}, got {type(actions).__name__}."
                ) from err
        if tuple(a.shape) != self.action_space.shape:
            raise ValueError(
                f"actions must have shape {self.action_space.shape} (num_envs, *single_action_space.shape), "
                f"got {tuple(a.shape)}."
            )
        return a

    def _reset_mask(self, mask: Any) -> torch.Tensor:
        if isinstance(mask, torch.Tensor):
            ok = mask.dtype == torch.bool
            m = mask.to(self.device)
        else:
            arr = np.asarray(mask)
            ok = arr.dtype == np.bool_
            m = torch.as_tensor(arr, device=self.device)
        if not ok:
            raise TypeError(f"options['reset_mask'] must be a bool array, got dtype {m.dtype}.")
        if tuple(m.shape) != (self.num_envs,):
            raise ValueError(f"options['reset_mask'] must have shape ({self.num_envs},), got {tuple(m.shape)}.")
        if not bool(m.any()):
            raise ValueError("options['reset_mask'] must contain at least one True value.")
        return m

    def _params_option(self, params: Mapping[str, Any] | None, mask: torch.Tensor | None) -> dict[str, torch.Tensor]:
        if not params:
            return {}
        from torchrl_shac.envs.base import per_world_param  # Warp is imported only when params are given

        if not isinstance(params, Mapping):
            raise TypeError(f"options['params'] must be a mapping name -> value, got {type(params).__name__}.")
        spec = self.env.observation_spec
        known = list(spec["params"].keys()) if "params" in spec.keys() else []
        out = {}
        for name, value in params.items():
            if name not in known:
                raise ValueError(f"options['params']: unknown physics parameter {name!r}; the env has {known}.")
            v = per_world_param(value, self.num_envs, self.device, name=f"options['params'][{name!r}]")
            if mask is not None and self._td is not None:
                v = torch.where(mask, v, self._td.get(("params", name)))
            out[name] = v
        return out

    def _partial_reset(
        self, td: TensorDictBase, mask: torch.Tensor, params: Mapping[str, torch.Tensor] | None = None
    ) -> TensorDictBase:
        """Reset the worlds of ``mask`` (bool ``[num_envs]``); the others keep ``td``'s entries."""
        td_in = td.clone(False)
        for name, value in (params or {}).items():
            td_in.set(("params", name), value)
        done_shape = self.env.full_done_spec["done"].shape
        td_in.set("_reset", mask.reshape(done_shape))
        out = self.env.reset(td_in)
        return out.exclude("_reset")

    def __repr__(self) -> str:
        name = self.spec.id if self.spec is not None else type(self.env).__name__
        return f"WarpVectorEnv({name}, num_envs={self.num_envs}, autoreset_mode={self.autoreset_mode.name})"


class WarpGymEnv(gymnasium.Env):
    """A one-world TorchRL env (``batch_size=[1]``) as a ``gymnasium.Env``.

    What ``gymnasium.make("torchrl_shac/...")`` builds. Observations are unbatched
    (``(obs_dim,)``); rewards are Python floats and ``terminated``/``truncated`` Python bools.
    Prefer :class:`WarpVectorEnv` for speed: it steps all worlds in one batched call.

    Args:
        env: a TorchRL env with ``batch_size=[1]``.

    Keyword Args:
        array_type: ``"numpy"`` or ``"torch"`` observations (``metadata["torch"]`` tells which;
            with ``"torch"``, Gymnasium's passive checker warns about the type: pass
            ``disable_env_checker=True`` to ``gymnasium.make``).
        observation_key: TensorDict key of the observation.
        action_key: TensorDict key of the action.

    Raises:
        ValueError: ``env`` has more (or fewer) than one world.

    Examples:
        >>> import gymnasium
        >>> import torchrl_shac  # registers the ids
        >>> env = gymnasium.make("torchrl_shac/CartpoleSwingUp-v0")
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, env.action_space
        ((5,), Box(-1.0, 1.0, (1,), float32))
        >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        >>> type(reward), terminated, truncated
        (<class 'float'>, False, False)
    """

    def __init__(
        self,
        env: EnvBase,
        *,
        array_type: str = "numpy",
        observation_key: str = "observation",
        action_key: str = "action",
    ) -> None:
        if not isinstance(env, EnvBase):
            raise TypeError(f"env must be a TorchRL EnvBase, got {type(env).__name__}.")
        if tuple(env.batch_size) != (1,):
            raise ValueError(
                f"WarpGymEnv wraps one world (batch_size=[1]), got batch_size={list(env.batch_size)}; "
                "use WarpVectorEnv for batched envs."
            )
        self._vec = WarpVectorEnv(
            env,
            array_type=array_type,
            autoreset_mode=AutoresetMode.DISABLED,
            observation_key=observation_key,
            action_key=action_key,
        )
        self.env = env
        self.array_type = self._vec.array_type
        self.observation_space = self._vec.single_observation_space
        self.action_space = self._vec.single_action_space
        self.metadata = {"render_modes": [], "torch": self.array_type == "torch"}
        self.render_mode = None
        self._ended = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray | torch.Tensor, dict[str, Any]]:
        """Start an episode; ``seed`` re-seeds the env, ``options={"params": {name: value}}`` sets physics."""
        seed = _check_seed(seed)
        super().reset(seed=seed)
        options = dict(options or {})
        if "reset_mask" in options:
            raise ValueError("options['reset_mask'] applies to vector envs only; WarpGymEnv has one world.")
        obs, info = self._vec.reset(seed=seed, options=options)
        self._ended = False
        return obs[0], info

    def step(self, action: np.ndarray | torch.Tensor) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """One step; after ``terminated or truncated`` call :meth:`reset`."""
        if self._ended:
            raise RuntimeError("the episode has ended (terminated or truncated); call reset() before step().")
        if isinstance(action, torch.Tensor):
            batched = action.reshape(1, *action.shape)
        else:
            batched = np.asarray(action)[None]
        if tuple(batched.shape[1:]) != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {tuple(batched.shape[1:])}.")
        obs, reward, terminated, truncated, vinfo = self._vec.step(batched)
        term, trunc = bool(terminated[0]), bool(truncated[0])
        self._ended = term or trunc
        info = {"nonfinite": True} if "nonfinite" in vinfo else {}
        return obs[0], float(reward[0]), term, trunc, info

    def close(self) -> None:
        """Close the wrapped TorchRL env."""
        self._vec.close()
        super().close()

    @property
    def torchrl_env(self) -> EnvBase:
        """The wrapped TorchRL env."""
        return self.env


def _env_kwargs(max_episode_steps: int | None, kwargs: dict[str, Any]) -> dict[str, Any]:
    if max_episode_steps is not None:
        if kwargs.get("episode_length") not in (None, max_episode_steps):
            raise ValueError(
                f"max_episode_steps={max_episode_steps} and episode_length={kwargs['episode_length']} disagree; "
                "give one of them."
            )
        kwargs["episode_length"] = int(max_episode_steps)
    kwargs.setdefault("requires_grad", False)
    return kwargs


def make_vector_env(
    env_name: str,
    num_envs: int = 1,
    *,
    device: torch.device | str = "cpu",
    array_type: str = "numpy",
    autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
    max_episode_steps: int | None = None,
    **env_kwargs: Any,
) -> WarpVectorEnv:
    """Build ``make_env(env_name, num_envs=num_envs, ...)`` as a :class:`WarpVectorEnv`.

    The ``vector_entry_point`` of the Gymnasium ids: ``gymnasium.make_vec("torchrl_shac/Ant-v0",
    num_envs=64, device="cuda:0", array_type="torch")`` calls it.

    Args:
        env_name: a :func:`~torchrl_shac.envs.list_envs` name, e.g. ``"ant"``.
        num_envs: number of worlds.

    Keyword Args:
        device: ``"cpu"`` or ``"cuda:N"``.
        array_type: ``"numpy"`` or ``"torch"``.
        autoreset_mode: see :class:`WarpVectorEnv`.
        max_episode_steps: Gymnasium's name of the env's ``episode_length``.
        **env_kwargs: forwarded to the env's constructor (``seed``, ``episode_length``,
            ``early_termination``, ``stochastic_init``, ...); ``requires_grad`` defaults to
            ``False`` (no tape is recorded).
    """
    from torchrl_shac.envs import make_env

    env = make_env(env_name, num_envs=num_envs, device=device, **_env_kwargs(max_episode_steps, env_kwargs))
    return WarpVectorEnv(env, array_type=array_type, autoreset_mode=autoreset_mode)


def make_gym_env(
    env_name: str,
    *,
    device: torch.device | str = "cpu",
    array_type: str = "numpy",
    max_episode_steps: int | None = None,
    render_mode: str | None = None,
    **env_kwargs: Any,
) -> WarpGymEnv:
    """Build a one-world ``make_env(env_name, num_envs=1, ...)`` as a :class:`WarpGymEnv`.

    The ``entry_point`` of the Gymnasium ids (``gymnasium.make``); arguments as in
    :func:`make_vector_env`. Through ``gymnasium.make``, pass the episode length as
    ``episode_length=N``: Gymnasium keeps ``gymnasium.make(..., max_episode_steps=N)`` for itself
    (a ``TimeLimit`` wrapper, which cannot lengthen the env's own ``episode_length``); called
    directly, or through ``gymnasium.make_vec``, ``max_episode_steps`` sets ``episode_length``.

    Raises:
        ValueError: a ``render_mode`` (rendering is not supported).
    """
    if render_mode is not None:
        raise ValueError(f"render_mode={render_mode!r} is not supported: the envs have no renderer.")
    from torchrl_shac.envs import make_env

    env = make_env(env_name, num_envs=1, device=device, **_env_kwargs(max_episode_steps, env_kwargs))
    return WarpGymEnv(env, array_type=array_type)
