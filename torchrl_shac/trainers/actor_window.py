"""SHAC's actor pass over one window: rollout, actor loss and backward, eager or replayed from a CUDA graph.

The window, top to bottom (:meth:`ActorWindow.rollout`): ``horizon`` times, the stochastic actor
acts, the differentiable env steps (its transforms included), and the worlds that are done are
reset in place with :meth:`~torchrl_shac.envs.WarpEnv.reset_done` (initial states drawn for every
world and selected with ``torch.where``). Nothing in it reads the device back: TorchRL's
``rollout`` checks ``done`` on the host after every step (two synchronisations per step), which on
a GPU stalls the host until the device drains, and which a CUDA graph cannot capture.

With ``cuda_graph=True`` the whole pass (every step forward, the actor loss and the backward into
the actor's parameters) is captured once in a CUDA graph on the second call and replayed
afterwards: the start state goes into static buffers, the parameters are updated in place by the
optimiser, and the random draws (exploration noise, initial states of reset worlds) come from the
graph-safe state of torch's CUDA generator and of the env's own generator, so that restoring both
(:func:`~torchrl_shac.trainers.checkpoint.set_rng_state`) replays the same noise, which is what
SHAC-ASAM's second pass at the perturbed weights needs. Warp is told of the capture
(:meth:`~torchrl_shac.envs.WarpEnv.graph_capture`), so that the buffers an env allocates itself in a
step are freed inside the graph instead of invalidating it. On Ant at 64 worlds on an H200 the
replayed window ran 19,570 env-steps/s against 7,804 eagerly (``benchmarks/graph_capture.py``,
session 9) and a SHAC epoch took 0.131 s against 0.301 s.
"""

from __future__ import annotations

import traceback
import warnings

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_shac._validation import is_int

__all__ = ["ActorWindow"]


class ActorWindow:
    """Forward and backward of SHAC's actor loss over one ``horizon``-step window.

    Args:
        env: a differentiable batched env whose base is a :class:`~torchrl_shac.envs.WarpEnv`
            (optionally a ``TransformedEnv``; its transforms run in every step and reset).
        actor: the stochastic policy (a TensorDict module writing ``"action"``).
        loss: the :class:`~torchrl_shac.objectives.SHACLoss` whose :meth:`loss_actor` is
            backpropagated into ``actor``'s parameters.

    Keyword Args:
        horizon: steps per window.
        cuda_graph: capture the pass in a CUDA graph on the second call (the first runs eagerly
            and is the warm-up) and replay it afterwards. CUDA only. If the capture fails, the
            window warns once with the reason and stays eager.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_shac.envs import make_env
        >>> from torchrl_shac.modules import make_shac_actor, make_shac_critic
        >>> from torchrl_shac.objectives import SHACLoss
        >>> from torchrl_shac.trainers import ActorWindow
        >>> env = make_env("cartpole_swingup", num_envs=4, seed=0)
        >>> actor = make_shac_actor(5, 1, (16,))
        >>> loss = SHACLoss(actor, make_shac_critic(5, (16,)))
        >>> window = ActorWindow(env, actor, loss, horizon=8)
        >>> rollout, loss_actor, last = window(env.reset())
        >>> rollout.batch_size, all(p.grad is not None for p in actor.parameters())
        (torch.Size([4, 8]), True)
    """

    def __init__(self, env: EnvBase, actor, loss, *, horizon: int, cuda_graph: bool = False) -> None:
        if not is_int(horizon) or horizon < 1:
            raise ValueError(f"horizon must be a positive int, got {horizon!r}.")
        base = env.base_env if isinstance(env, TransformedEnv) else env
        if not hasattr(base, "reset_done"):
            raise TypeError(
                f"ActorWindow needs an env built on torchrl_shac's WarpEnv (it resets done worlds with "
                f"reset_done), got {type(base).__name__}."
            )
        self.env, self.base_env = env, base
        self.transform = env.transform if isinstance(env, TransformedEnv) else None
        self.actor, self.loss, self.horizon = actor, loss, horizon
        #: the entries of a start TensorDict that the window reads (the others are ignored)
        self.start_keys = ["observation", "step_count", "done", *[("state", k) for k in base.state_keys],
                           *[("params", k) for k in base.param_keys]]
        self.params = [p for p in actor.parameters() if p.requires_grad]
        self.cuda_graph = bool(cuda_graph) and torch.device(env.device).type == "cuda"
        self._calls = 0
        self.capture_error: str | None = None  # the traceback of a capture that failed
        self._graph: torch.cuda.CUDAGraph | None = None
        self._static: dict | None = None
        self._stream: torch.cuda.Stream | None = None  # the warm-up's and the capture's

    def reset(self) -> None:
        """Drop the captured graph (after the parameters or their ``.grad`` were replaced, e.g. by
        ``load_state_dict``); the next call re-captures it."""
        self._graph, self._static, self._calls = None, None, 0

    # ------------------------------------------------------------------ the arithmetic
    def rollout(self, start: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        """The window from ``start``: the ``[num_envs, horizon]`` rollout, carrying the graph, and
        the TensorDict the next window starts from (done worlds reset)."""
        # only the entries a step reads, through the same reset as every later step, so that all
        # steps carry the same entries (a start from env.reset() or an older checkpoint may hold
        # others); no world of a window's start is done, so nothing is reset here
        td = self._reset_done(start.select(*self.start_keys))
        steps = []
        with set_exploration_type(ExplorationType.RANDOM):
            for _ in range(self.horizon):
                td = self.env.step(self.actor(td))
                steps.append(td)
                # the next step's input is the step's "next" entries (what step_mdp would keep of
                # them; the reset below rebuilds the TensorDict, so the rest would be dropped anyway)
                td = self._reset_done(td.get("next").copy())
        return torch.stack(steps, dim=1), td

    def _reset_done(self, td: TensorDictBase) -> TensorDictBase:
        reset = self.base_env.reset_done(td)
        if self.transform is not None:
            td.set("_reset", td.get("done"))
            reset = self.transform._reset(td, reset)
        return reset

    def _pass(self, start: TensorDictBase) -> tuple[TensorDictBase, torch.Tensor, TensorDictBase]:
        rollout, last = self.rollout(start)
        loss_actor = self.loss.loss_actor(rollout)
        loss_actor.backward()
        return rollout.detach(), loss_actor.detach(), last.detach()

    # ------------------------------------------------------------------ the call
    def __call__(self, start: TensorDictBase) -> tuple[TensorDictBase, torch.Tensor, TensorDictBase]:
        """One pass from ``start``: the actor's gradients land in ``p.grad`` (overwritten, not
        accumulated: clear them first in eager mode, as ``backward`` accumulates).

        Returns:
            ``(rollout, loss_actor, last)``: the detached rollout ``[num_envs, horizon]``, the
            detached actor loss and the next window's detached start.
        """
        self._calls += 1
        if not self.cuda_graph:
            return self._pass(start)
        if self._calls == 1:
            return self._warm_up(start)
        if self._graph is None:
            try:
                self._capture(start)
            except Exception as err:  # noqa: BLE001 - anything that stops a capture: run eagerly
                self.capture_error = traceback.format_exc()
                warnings.warn(
                    f"ActorWindow: the window could not be captured in a CUDA graph ({type(err).__name__}: "
                    f"{str(err)[:300]}); running it eagerly.",
                    RuntimeWarning,
                    stacklevel=2,
                )
                self._recover_from_failed_capture()
                self.cuda_graph, self._graph, self._static = False, None, None
                for p in self.params:
                    p.grad = None
                return self._pass(start)
        s = self._static
        _load_static(s["start"], start)
        for p, g in zip(self.params, s["grads"], strict=True):
            p.grad = g  # the graph writes these tensors; an optimiser's zero_grad may have dropped them
        self._graph.replay()
        return s["rollout"].clone(), s["loss"].clone(), s["last"].clone()

    def _warm_up(self, start: TensorDictBase):
        """The first pass, eagerly on a side stream (lazy initialisations, Warp module loads and
        library handles happen here, not during capture)."""
        device = torch.device(self.env.device)
        side = self._side_stream()
        side.wait_stream(torch.cuda.current_stream(device))
        with torch.cuda.stream(side):
            out = self._pass(start)
        torch.cuda.current_stream(device).wait_stream(side)
        return out

    def _side_stream(self) -> torch.cuda.Stream:
        """One stream for the warm-up and the capture: autograd nodes that outlive a pass (a
        parameter's gradient accumulator) then belong to the stream the graph is captured on."""
        if self._stream is None:
            self._stream = torch.cuda.Stream(device=torch.device(self.env.device))
        return self._stream

    def _capture(self, start: TensorDictBase) -> None:
        device = torch.device(self.env.device)
        static_start = _static_copy(start.select(*self.start_keys))
        torch.cuda.synchronize(device)
        graph = torch.cuda.CUDAGraph()
        graph.register_generator_state(self.base_env._generator)
        for p in self.params:
            p.grad = None  # allocated inside the graph's pool by the captured backward, then rewritten
        side = self._side_stream()
        with torch.cuda.graph(graph, stream=side), self.base_env.graph_capture(side):
            rollout, loss, last = self._pass(static_start)
        self._graph = graph
        self._static = {"start": static_start, "rollout": rollout, "loss": loss, "last": last,
                        "grads": [p.grad for p in self.params]}

    def _recover_from_failed_capture(self) -> None:
        """Leave the random generators usable after a capture that raised.

        ``torch.cuda.graph`` puts every generator registered with the graph (torch's default CUDA
        generator and the env's) into capture mode and takes them out only when the capture ends
        cleanly; after a failed one, every later draw outside a capture raises "Offset increment
        outside graph capture encountered unexpectedly". An empty capture registering the same
        generators ends cleanly and takes them out of capture mode, their seeds and offsets
        untouched, so the eager fallback draws from where the failed capture started.
        """
        device = torch.device(self.env.device)
        torch.cuda.synchronize(device)
        heal = torch.cuda.CUDAGraph()
        heal.register_generator_state(self.base_env._generator)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "the CUDA graph is empty"
            with torch.cuda.graph(heal, stream=self._side_stream()):
                pass
        del heal
        torch.cuda.synchronize(device)


def _static_copy(td: TensorDictBase) -> TensorDictBase:
    """Dense copies of every entry of ``td`` (an expanded input would give a buffer that cannot be
    written into), the graph's static input."""
    return td.apply(lambda t: torch.empty_like(t, memory_format=torch.contiguous_format).copy_(t))


def _load_static(static: TensorDictBase, td: TensorDictBase) -> None:
    """Copy ``td``'s entries into the static buffers, entry by entry.

    Raises:
        KeyError: naming the entry, if ``td`` lacks one the graph was captured with.
    """
    for key, buf in static.items(True, True):
        value = td.get(key, None)
        if value is None:
            raise KeyError(
                f"the window's start lacks {key!r}, which the captured graph reads; start every window from "
                "the previous window's last TensorDict (or env.reset()), or call ActorWindow.reset() to re-capture."
            )
        buf.copy_(value)
