"""``WarpEnv``: the TorchRL base of every differentiable Warp environment in this package.

The contract, in one place:

* **Batched.** ``batch_size=[num_envs]`` worlds on one device (``"cpu"`` or ``"cuda:N"``). All
  physics runs in Warp kernels launched by the subclass hook :meth:`WarpEnv._simulate`.
* **State in the TensorDict.** Every simulator array lives under ``("state", name)`` as a float32
  tensor of shape ``[num_envs, dim]``, the physics parameters under ``("params", name)`` with shape
  ``[num_envs]``, the step counter under ``"step_count"``. Observations are computed from the state
  (and the last action, where the observation shows it), so any saved TensorDict is a restart point:
  ``env.rollout(h, policy, tensordict=saved, auto_reset=False)`` re-simulates the same window.
* **Gradients.** :meth:`_step` calls :class:`~torchrl_shac.envs._bridge.WarpStepFunction`, which
  records the substeps on a ``wp.Tape`` and, in backward, returns the adjoints of the action, the
  incoming state and the physics parameters. Observation, reward and termination are computed in
  torch on the simulator's outputs, so the whole TensorDict of a rollout carries the graph. Under
  ``torch.no_grad()``, with ``requires_grad=False`` or when no input requires grad, the step takes
  a tape-free fast path.
* **Resets.** Full and partial (``"_reset"`` mask) resets sample stochastic initial states from the
  env's own ``torch.Generator``; worlds that are not reset keep their tensors (and graph). Physics
  parameters given in the reset TensorDict are used; otherwise a full reset takes the env's
  defaults (the nominal values, or those given to :meth:`set_physics_params`) and a partial reset
  (TorchRL's auto-reset) keeps each world's parameters of the last step. :meth:`reset_done` is
  the partial reset of the done worlds without a host synchronisation (CUDA-graph capturable).
* **Non-finite safety.** A world whose state, observation or reward becomes NaN/inf gets reward 0,
  a zero observation and ``terminated=True`` (so TorchRL resets it), is flagged in
  ``("info", "nonfinite")`` and counted in :attr:`num_nonfinite_resets`; its gradients are zeroed
  so that nothing leaks into other worlds. Where the simulation's own outputs are non-finite, the
  world also keeps its previous (finite) state; one whose state is finite but whose reward or
  observation overflows keeps the new state until its reset. A world whose finite state is still
  unusable by an env's own rule (:meth:`_invalid_state`, e.g. the Humanoid's ``|q| > 1e6``) is
  treated the same way. Worlds whose *backward* adjoints are non-finite are zeroed and counted in
  :attr:`num_nonfinite_grads`.

Subclasses implement :meth:`_state_layout`, :meth:`_param_defaults`, :meth:`_simulate`,
:meth:`_sample_initial_state`, :meth:`_compute_observation`, :meth:`_compute_reward` and optionally
:meth:`_compute_terminated`, :meth:`_invalid_state`, :meth:`_aux_layout` and :meth:`_build`.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Mapping, Sequence

import torch
import warp as wp
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_shac._validation import is_int, is_integral
from torchrl_shac.envs._bridge import WarpStepFunction, flat_float32, warp_stream, warp_view

__all__ = ["WarpEnv", "resolve_device"]

# Warp prints a banner and a line per loaded kernel module; keep quiet unless asked to be verbose.
if not os.environ.get("TORCHRL_SHAC_WARP_VERBOSE"):
    wp.config.log_level = max(wp.config.log_level, logging.WARNING)

_WARP_READY = False


def _init_warp() -> None:
    global _WARP_READY
    if not _WARP_READY:
        wp.init()
        _WARP_READY = True


def resolve_device(device: torch.device | str | int) -> torch.device:
    """The torch device a :class:`WarpEnv` runs on (``"cuda"`` resolved to the current index).

    Raises:
        ValueError: for a string torch cannot parse, a CUDA device torch sees no GPU for, or
            another device type (the message names the fix).
    """
    try:
        dev = torch.device(device)
    except (TypeError, RuntimeError) as err:
        raise ValueError(f"device={device!r} is not a valid torch device; use 'cpu' or 'cuda:N'.") from err
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device={device!r} asks for CUDA but torch sees no GPU; use device='cpu'.")
        dev = torch.device("cuda", torch.cuda.current_device() if dev.index is None else dev.index)
    elif dev.type != "cpu":
        raise ValueError(f"device={device!r} is not supported; WarpEnv runs on 'cpu' or 'cuda:N'.")
    return dev


class WarpEnv(EnvBase):
    """Base class of the batched, differentiable Warp environments.

    Keyword Args:
        num_envs: number of worlds simulated in parallel (the TensorDict batch size).
        device: ``"cpu"`` or ``"cuda:N"``; Warp kernels and all tensors live there.
        requires_grad: if ``False`` the step never records a tape (inference / PPO use): no
            gradient flows through the physics, though a reward term computed in torch from the
            action (e.g. an action penalty) still has one.
        episode_length: steps after which a world is truncated; defaults to the env's own.
        early_termination: whether the env's termination rule (e.g. a fallen torso) applies.
        stochastic_init: sample perturbed initial states; ``False`` gives the nominal start pose.
        seed: seed of the env's ``torch.Generator``; ``None`` draws one from torch's default RNG.

    The counters :attr:`num_nonfinite_resets` and :attr:`num_nonfinite_grads` report the non-finite
    safety at work.
    """

    #: Per-env constants that subclasses set.
    observation_dim: int = 0
    action_dim: int = 0
    default_episode_length: int = 1000
    frame_dt: float = 1.0 / 60.0
    substeps: int = 1

    batch_locked = True

    def __init__(
        self,
        *,
        num_envs: int = 1,
        device: torch.device | str = "cpu",
        requires_grad: bool = True,
        episode_length: int | None = None,
        early_termination: bool = True,
        stochastic_init: bool = True,
        seed: int | None = None,
    ) -> None:
        if not is_int(num_envs) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}.")
        episode_length = self.default_episode_length if episode_length is None else episode_length
        if not is_int(episode_length) or episode_length < 1:
            raise ValueError(f"episode_length must be a positive int, got {episode_length!r}.")
        for name, flag in (("requires_grad", requires_grad), ("early_termination", early_termination),
                           ("stochastic_init", stochastic_init)):
            if not isinstance(flag, bool):  # bool("false") would be True
                raise ValueError(f"{name} must be True or False, got {flag!r}.")
        if seed is not None and not is_integral(seed):
            raise ValueError(f"seed must be an int or None, got {seed!r}.")
        dev = resolve_device(device)
        _init_warp()
        super().__init__(device=dev, batch_size=torch.Size([num_envs]))
        self.num_envs = num_envs
        self.requires_grad = requires_grad
        self.episode_length = episode_length
        self.early_termination = early_termination
        self.stochastic_init = stochastic_init
        self.wp_device = wp.device_from_torch(dev)
        # counters live on the device (no sync per step); read them through the properties
        self._nonfinite_resets = torch.zeros((), dtype=torch.int64, device=dev)
        self._nonfinite_grads = torch.zeros((), dtype=torch.int64, device=dev)
        self._state_dims = dict(self._state_layout())
        self._aux_dims = dict(self._aux_layout())
        self._nominal_params = {k: float(v) for k, v in self._param_defaults().items()}
        self._default_params = {
            k: torch.full((num_envs,), v, dtype=torch.float32, device=dev) for k, v in self._nominal_params.items()
        }
        self._last_params: dict[str, torch.Tensor] = {}
        self._generator = torch.Generator(device=dev)
        self._build()
        if dev.type == "cuda":
            # what _build uploaded on Warp's own stream is done before any step runs on torch's
            # stream (torch_stream does not synchronise the two streams at every step)
            wp.synchronize_device(self.wp_device)
        self._make_specs()
        self._set_seed(seed)

    # ------------------------------------------------------------------ subclass hooks
    def _state_layout(self) -> Mapping[str, int]:
        """Per-world size of each simulator state array, e.g. ``{"joint_q": 2, "joint_qd": 2}``."""
        raise NotImplementedError

    def _aux_layout(self) -> Mapping[str, int]:
        """Per-world size of extra simulator outputs that are not state (e.g. body poses)."""
        return {}

    def _param_defaults(self) -> Mapping[str, float]:
        """Nominal value of every physics parameter, each carried per world in ``("params", k)``."""
        raise NotImplementedError

    def _build(self) -> None:
        """Build models and constant buffers; runs after the base attributes exist."""

    def _simulate(
        self,
        action: wp.array,
        state_in: Mapping[str, wp.array],
        params: Mapping[str, wp.array],
        state_out: Mapping[str, wp.array],
    ) -> None:
        """Launch the Warp kernels of one control step (all substeps).

        Arrays are flat, world-major float32 (index ``world * dim + j``); ``params[k]`` has one
        entry per world. The call may be recorded on a ``wp.Tape``: write every intermediate to a
        freshly allocated (or per-substep) array, never to an input, and never overwrite an array
        after a recorded kernel has read it. ``state_out`` holds state and auxiliary outputs.

        Recording is signalled by the ``state_out`` arrays having gradient buffers
        (``requires_grad``); give intermediates gradient buffers exactly then. When recording, the
        action and the state inputs have gradient buffers too, a physics parameter only if its
        gradient was asked for.
        """
        raise NotImplementedError

    def _sample_initial_state(self, n: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
        """Initial states ``{name: [n, dim]}``; stochastic when :attr:`stochastic_init` is set."""
        raise NotImplementedError

    def _compute_observation(
        self, state: Mapping[str, torch.Tensor], action: torch.Tensor, params: Mapping[str, torch.Tensor]
    ) -> torch.Tensor:
        """Observation ``[num_envs, observation_dim]`` from a state and the last action."""
        raise NotImplementedError

    def _compute_reward(
        self,
        obs: torch.Tensor,
        state: Mapping[str, torch.Tensor],
        action: torch.Tensor,
        params: Mapping[str, torch.Tensor],
    ) -> torch.Tensor:
        """Reward ``[num_envs]`` of the step that led to ``state`` under ``action``."""
        raise NotImplementedError

    def _compute_terminated(self, obs: torch.Tensor, state: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Early termination ``[num_envs]`` bool (only used when ``early_termination``)."""
        return torch.zeros(obs.shape[0], dtype=torch.bool, device=obs.device)

    def _invalid_state(self, state: Mapping[str, torch.Tensor]) -> torch.Tensor | None:
        """Worlds ``[num_envs]`` whose finite next state is still unusable (e.g. exploded), or ``None``.

        They are treated like a non-finite state, whatever ``early_termination``: reward and
        observation 0, state kept from before the step, terminated, counted in
        :attr:`num_nonfinite_resets`.
        """
        return None

    # ------------------------------------------------------------------ public API
    @property
    def state_keys(self) -> list[str]:
        """Names of the simulator state entries, in the bridge's positional order."""
        return list(self._state_dims)

    @property
    def aux_keys(self) -> list[str]:
        """Names of the auxiliary simulator outputs."""
        return list(self._aux_dims)

    @property
    def param_keys(self) -> list[str]:
        """Names of the physics parameters carried under ``("params", name)``."""
        return list(self._nominal_params)

    @property
    def nominal_params(self) -> dict[str, float]:
        """The env's nominal physics parameters (a copy)."""
        return dict(self._nominal_params)

    def physics_params(self) -> dict[str, torch.Tensor]:
        """The per-world defaults used at the next reset (copies)."""
        return {k: v.clone() for k, v in self._default_params.items()}

    def set_physics_params(self, **values: float | torch.Tensor) -> None:
        """Set the per-world physics parameters used by the next reset.

        Each value is a float (all worlds) or a tensor broadcastable to ``[num_envs]``. A reset
        TensorDict that carries ``("params", name)`` overrides these for its worlds; an ongoing
        rollout keeps the parameters of its TensorDict until a reset without them.

        Raises:
            KeyError: for a name the env does not have.
            ValueError: for a non-finite value or a wrong shape.
        """
        for name, value in values.items():
            if name not in self._default_params:
                raise KeyError(
                    f"{type(self).__name__} has no physics parameter {name!r}; choose from {self.param_keys}."
                )
            self._default_params[name] = per_world_param(value, self.num_envs, self.device, name=name)

    def reset_physics_params(self) -> None:
        """Restore the nominal physics parameters for later resets."""
        self.set_physics_params(**self._nominal_params)

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        n, dev = self.num_envs, self.device
        state = Composite(
            {k: Unbounded((n, d), dtype=torch.float32, device=dev) for k, d in self._state_dims.items()},
            shape=(n,),
            device=dev,
        )
        params = Composite(
            {k: Unbounded((n,), dtype=torch.float32, device=dev) for k in self._nominal_params},
            shape=(n,),
            device=dev,
        )
        info = Composite(nonfinite=Binary(n=1, shape=(n, 1), dtype=torch.bool, device=dev), shape=(n,), device=dev)
        self.observation_spec = Composite(
            observation=Unbounded((n, self.observation_dim), dtype=torch.float32, device=dev),
            state=state,
            params=params,
            step_count=Bounded(0, self.episode_length, shape=(n, 1), dtype=torch.int64, device=dev),
            info=info,
            shape=(n,),
            device=dev,
        )
        # state and params are inputs of the step too: TorchRL then hands them to ``_reset`` (also through
        # a TransformedEnv), so partial resets keep each world's parameters (as Brax does for its state)
        self.state_spec = Composite(state=state.clone(), params=params.clone(), shape=(n,), device=dev)
        self.action_spec = Bounded(-1.0, 1.0, shape=(n, self.action_dim), dtype=torch.float32, device=dev)
        self.reward_spec = Unbounded(shape=(n, 1), dtype=torch.float32, device=dev)
        self.full_done_spec = Composite(
            done=Binary(n=1, shape=(n, 1), dtype=torch.bool, device=dev),
            terminated=Binary(n=1, shape=(n, 1), dtype=torch.bool, device=dev),
            truncated=Binary(n=1, shape=(n, 1), dtype=torch.bool, device=dev),
            shape=(n,),
            device=dev,
        )

    # ------------------------------------------------------------------ seeding
    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(torch.randint(0, 2**62, (1,)).item())
        self._generator.manual_seed(int(seed))

    # ------------------------------------------------------------------ simulation
    def _simulate_tensors(
        self,
        action: torch.Tensor,
        states: Sequence[torch.Tensor],
        params: Sequence[torch.Tensor],
        tape_holder: object | None = None,
        needs_grad: Sequence[bool] | None = None,
    ) -> tuple[torch.Tensor, ...]:
        """Run :meth:`_simulate` on tensors; with ``tape_holder`` record a tape on it.

        Returns the outputs (state, then auxiliary arrays, each ``[num_envs, dim]``) followed by a
        bool ``[num_envs]`` that is ``True`` where all of a world's outputs are finite.

        ``needs_grad`` (one flag per input: action, states, params) drops the Warp gradient
        buffers of the physics parameters whose gradients autograd did not ask for (the action
        and the states get one whenever the call is recorded, see :meth:`_simulate`).
        """
        record = tape_holder is not None
        n_in = 1 + len(states) + len(params)
        flags = [record] * n_in
        if needs_grad is not None:
            flags[1 + len(states):] = [record and bool(f) for f in needs_grad[1 + len(states):]]
        dims = {**self._state_dims, **self._aux_dims}
        n = self.num_envs
        ins = [flat_float32(t) for t in (action, *states, *params)]
        # the outputs, and (when recording) one zero-filled buffer holding every gradient of the step
        outs = [torch.empty((n, d), dtype=torch.float32, device=self.device) for d in dims.values()]
        grads: list[torch.Tensor | None] = [None] * (n_in + len(outs))
        if record:
            sizes = [t.numel() for t, f in zip(ins, flags, strict=True) if f] + [o.numel() for o in outs]
            buf = iter(torch.zeros(sum(sizes), dtype=torch.float32, device=self.device).split(sizes))
            grads = [next(buf) if f else None for f in flags] + [next(buf) for _ in outs]
        # every Warp launch goes on torch's stream
        with self.torch_stream():
            views = [warp_view(t, g) for t, g in zip(ins, grads, strict=False)]
            a_wp = views[0]
            s_in = dict(zip(self._state_dims, views[1:1 + len(states)], strict=True))
            p_in = dict(zip(self._nominal_params, views[1 + len(states):n_in], strict=True))
            s_out = {k: warp_view(o.view(-1), g) for k, o, g in zip(dims, outs, grads[n_in:], strict=True)}
            if record:
                tape = wp.Tape()
                with tape:
                    self._simulate(a_wp, s_in, p_in, s_out)
                tape_holder.tape = tape
                tape_holder.in_arrays = [a_wp, *s_in.values(), *p_in.values()]
                tape_holder.out_arrays = list(s_out.values())
            else:
                self._simulate(a_wp, s_in, p_in, s_out)
        finite = self._finite_worlds(outs)
        if record:
            tape_holder.nonfinite = ~finite
        return (*outs, finite)

    def torch_stream(self):
        """A context in which Warp launches on torch's current CUDA stream (no-op on the CPU).

        Warp and torch then order their work on one stream, so tensors shared zero-copy are never
        read before they are written. Entering it does not make torch's stream wait for Warp's own
        stream (an event record and wait per step, and a dependency a CUDA graph capture cannot
        take): every Warp launch and allocation of a step happens inside this context, and the
        env synchronises Warp's stream once after building. Warp work of your own on another
        stream is yours to synchronise.
        """
        if self.device.type != "cuda":
            return contextlib.nullcontext()
        return wp.ScopedStream(warp_stream(torch.cuda.current_stream(self.device)), sync_enter=False)

    @contextlib.contextmanager
    def graph_capture(self, stream: torch.cuda.Stream):
        """Tell Warp that torch is capturing ``stream`` in a CUDA graph, for the duration of the
        context (enter it inside ``torch.cuda.graph(g, stream=stream)``; no-op on the CPU).

        Warp frees the buffers it allocates itself (e.g. the intermediate substep states of an env
        written with ``wp.empty_like``) at once unless it knows of a capture; a free during a
        capture it does not know of invalidates the capture (``cudaErrorStreamCaptureInvalidated``,
        and Warp prints ``operation not permitted when stream is capturing``). Inside this context
        Warp defers those frees and ties its allocations to the captured graph.
        """
        if self.device.type != "cuda":
            yield
            return
        wstream = warp_stream(stream)
        wp.capture_begin(stream=wstream, external=True, capture_mode=wp.CaptureMode.GLOBAL)
        try:
            yield
        except BaseException:
            with contextlib.suppress(RuntimeError):  # the capture failed already: that is the error to see
                wp.capture_end(stream=wstream)
            raise
        wp.capture_end(stream=wstream)

    @staticmethod
    def _finite_worlds(tensors: Sequence[torch.Tensor]) -> torch.Tensor:
        """``True`` for the worlds whose entries in all ``tensors`` (each ``[num_envs, ...]``) are
        finite; three ops whatever the number of tensors (a step launches ~35 in all)."""
        n = tensors[0].shape[0]
        rows = tensors[0].reshape(n, -1) if len(tensors) == 1 else torch.cat([t.reshape(n, -1) for t in tensors], 1)
        return torch.isfinite(rows).all(-1)

    def _count_nonfinite_grad(self, n: torch.Tensor) -> None:
        self._nonfinite_grads.add_(n)  # in place: no module attribute assignment per step

    @property
    def num_nonfinite_resets(self) -> int:
        """Worlds reset because their state, observation or reward became non-finite (or their state
        invalid, :meth:`_invalid_state`)."""
        return int(self._nonfinite_resets)

    @property
    def num_nonfinite_grads(self) -> int:
        """World-steps whose backward adjoints were non-finite (their gradients were zeroed)."""
        return int(self._nonfinite_grads)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        if action.shape != (self.num_envs, self.action_dim):
            raise ValueError(
                f"action must have shape [{self.num_envs}, {self.action_dim}], got {tuple(action.shape)}."
            )
        action = action.to(torch.float32).clamp(-1.0, 1.0)
        states = [tensordict.get(("state", k)) for k in self._state_dims]
        params = [tensordict.get(("params", k)) for k in self._nominal_params]
        # shapes only (no host sync): the kernels index flat buffers and would read past a short one
        for (k, d), s in zip(self._state_dims.items(), states, strict=True):
            if s.shape != (self.num_envs, d):
                raise ValueError(f"('state', {k!r}) must have shape [{self.num_envs}, {d}], got {tuple(s.shape)}.")
        for k, v in zip(self._nominal_params, params, strict=True):
            self._check_param_shape(k, v)
        inputs = (action, *states, *params)
        grad_path = self.requires_grad and torch.is_grad_enabled() and any(t.requires_grad for t in inputs)
        if grad_path:
            *outs, ok = WarpStepFunction.apply(self, *inputs)
        else:
            with torch.no_grad():
                *outs, ok = self._simulate_tensors(action, states, params)
        n_state = len(self._state_dims)
        next_state = dict(zip(self._state_dims, outs[:n_state], strict=True))
        aux = dict(zip(self._aux_dims, outs[n_state:], strict=True))
        invalid = self._invalid_state(next_state)
        if invalid is not None:
            ok = ok & ~invalid
        # no host sync on the hot path: the masks are applied unconditionally (cheap, elementwise)
        keep = ok.unsqueeze(-1)
        next_state = {k: torch.where(keep, v, s.detach()) for (k, v), s in zip(next_state.items(), states, strict=True)}
        aux = {k: torch.where(keep, v, 0.0) for k, v in aux.items()}
        param_map = dict(zip(self._nominal_params, params, strict=True))
        self._last_params.clear()  # updated in place: an attribute assignment on an EnvBase is slow
        self._last_params.update(param_map)
        full = {**next_state, **aux}
        obs = self._compute_observation(full, action, param_map)
        reward = self._compute_reward(obs, full, action, param_map)
        ok = ok & torch.isfinite(reward)
        if "observation" not in self._aux_dims:  # one that is a simulation output is in ``ok`` already
            ok = ok & torch.isfinite(obs).all(-1)
        bad = ~ok
        self._nonfinite_resets.add_(bad.sum())
        obs = torch.where(bad.unsqueeze(-1), 0.0, obs)
        reward = torch.where(bad, 0.0, reward)
        if self.early_termination:
            terminated = self._compute_terminated(obs, full)
        else:
            terminated = torch.zeros_like(bad)
        terminated = (terminated | bad).unsqueeze(-1)
        step_count = tensordict.get("step_count") + 1
        truncated = (step_count >= self.episode_length) & ~terminated
        # the entries are built here with the env's batch size and device: skip TensorDict's
        # per-entry validation (about half the cost of building them, on the hot path)
        td, bs, dev = TensorDict._new_unsafe, self.batch_size, self.device
        return td(
            {
                "observation": obs,
                "reward": reward.unsqueeze(-1),
                "done": terminated | truncated,
                "terminated": terminated,
                "truncated": truncated,
                "step_count": step_count,
                "state": td(next_state, batch_size=bs, device=dev),
                "params": td(param_map, batch_size=bs, device=dev),
                "info": td({"nonfinite": bad.unsqueeze(-1)}, batch_size=bs, device=dev),
            },
            batch_size=bs,
            device=dev,
        )

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        masked = tensordict is not None and "_reset" in tensordict.keys()
        mask = tensordict.get("_reset").reshape(self.num_envs) if masked else None
        # a world keeps its parameters through a partial (auto-)reset: TorchRL strips all but the
        # reset keys from the reset tensordict there, so the env remembers the last step's values
        fallback = self._last_params if masked and self._last_params else self._default_params
        params = {}
        for k, default in fallback.items():
            given = None if tensordict is None else tensordict.get(("params", k), None)
            params[k] = default.clone() if given is None else self._validated_param(k, given)
        keep = tensordict if masked and ("state", self.state_keys[0]) in tensordict.keys(True) else None
        return self._reset_worlds(params, mask, keep)

    def reset_done(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Reset the worlds of ``tensordict`` whose ``"done"`` is set; the others keep their entries.

        The auto-reset of a window that must not synchronise the host with the device (TorchRL's
        ``step_and_maybe_reset`` reads ``done`` back, and a CUDA graph cannot capture a read):
        initial states are drawn for every world and selected with ``torch.where``, so the call
        launches the same kernels whichever worlds are done. Each world keeps its physics
        parameters, as in a partial reset.

        Args:
            tensordict: a root TensorDict of this env (e.g. ``step_mdp`` of a step's output) with
                ``"done"``, ``("state", ...)``, ``("params", ...)``, ``"observation"`` and
                ``"step_count"``.

        Returns:
            A new TensorDict with the env's reset entries; other entries of ``tensordict`` (an
            action, a transform's output) are not carried over.
        """
        mask = tensordict.get("done").reshape(self.num_envs)
        params = {k: tensordict.get(("params", k)) for k in self.param_keys}
        return self._reset_worlds(params, mask, tensordict)

    def _reset_worlds(
        self, params: dict[str, torch.Tensor], mask: torch.Tensor | None, keep: TensorDictBase | None
    ) -> TensorDictBase:
        """Initial states for the worlds in ``mask`` (all if ``None``); with ``keep``, the other
        worlds keep its state, observation and step count. Reads nothing back from the device."""
        n, dev = self.num_envs, self.device
        init = self._sample_initial_state(n, self._generator)
        zero_action = torch.zeros((n, self.action_dim), dtype=torch.float32, device=dev)
        obs = self._compute_observation(init, zero_action, params)
        state = dict(init)
        step_count = torch.zeros((n, 1), dtype=torch.int64, device=dev)
        if mask is not None and keep is not None:
            m = mask.unsqueeze(-1)
            state = {k: torch.where(m, v, keep.get(("state", k))) for k, v in state.items()}
            if "observation" in keep.keys():
                obs = torch.where(m, obs, keep.get("observation"))
            if "step_count" in keep.keys():
                step_count = torch.where(m, step_count, keep.get("step_count"))
        false = torch.zeros((n, 1), dtype=torch.bool, device=dev)
        td, bs = TensorDict._new_unsafe, self.batch_size
        return td(
            {
                "observation": obs,
                "step_count": step_count,
                "state": td(state, batch_size=bs, device=dev),
                "params": td(params, batch_size=bs, device=dev),
                "info": td({"nonfinite": false.clone()}, batch_size=bs, device=dev),
                "done": false.clone(),
                "terminated": false.clone(),
                "truncated": false.clone(),
            },
            batch_size=bs,
            device=dev,
        )

    def _check_param_shape(self, name: str, value: torch.Tensor) -> None:
        if value.shape != (self.num_envs,):
            raise ValueError(f"('params', {name!r}) must have shape [{self.num_envs}], got {tuple(value.shape)}; "
                             "set per-world values with env.set_physics_params() or PhysicsVariation.")

    def _validated_param(self, name: str, value: torch.Tensor) -> torch.Tensor:
        value = torch.as_tensor(value, device=self.device)
        self._check_param_shape(name, value)
        return value if value.dtype == torch.float32 else value.to(torch.float32)

    # ------------------------------------------------------------------ helpers for subclasses
    def uniform(
        self, n: int, dim: int, low: float, high: float, *, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """``U(low, high)`` samples ``[n, dim]`` from ``generator`` (default: the env's own), zeros if
        not :attr:`stochastic_init`: what :meth:`_sample_initial_state` draws its noise with."""
        if not self.stochastic_init:
            return torch.zeros((n, dim), dtype=torch.float32, device=self.device)
        gen = self._generator if generator is None else generator
        u = torch.rand((n, dim), generator=gen, device=self.device, dtype=torch.float32)
        return low + (high - low) * u

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(num_envs={self.num_envs}, device={self.device}, "
            f"requires_grad={self.requires_grad}, episode_length={self.episode_length})"
        )


def per_world_param(
    value: float | torch.Tensor, num_envs: int, device: torch.device | str, *, name: str
) -> torch.Tensor:
    """A physics parameter as a finite float32 tensor ``[num_envs]`` (a float applies to every world).

    Raises:
        ValueError: naming ``name``, for a shape that does not broadcast or a non-finite value.
    """
    t = torch.as_tensor(value, dtype=torch.float32, device=device)
    try:
        t = t.expand(num_envs).clone()
    except RuntimeError as err:
        raise ValueError(
            f"{name}: expected a float or a tensor broadcastable to [{num_envs}], got shape {tuple(t.shape)}."
        ) from err
    if not torch.isfinite(t).all():
        raise ValueError(f"{name}: physics parameters must be finite.")
    return t


def wrap_angle(theta: torch.Tensor) -> torch.Tensor:
    """Angle wrapped to ``(-pi, pi]`` (differentiable almost everywhere)."""
    return torch.atan2(torch.sin(theta), torch.cos(theta))

