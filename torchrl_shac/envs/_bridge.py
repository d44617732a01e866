"""The autograd bridge between PyTorch and a Warp simulation step.

One call of :class:`WarpStepFunction` advances every world of a :class:`~torchrl_shac.envs.WarpEnv`
by one control step. Forward converts the incoming tensors to Warp arrays (zero-copy), runs the
env's ``_simulate`` hook on a ``wp.Tape`` and returns the next simulator state as fresh tensors.
Backward seeds the adjoints of those outputs, replays the tape backwards and hands the adjoints of
the action, the incoming state and the physics parameters back to autograd.

Worlds are independent, so a world whose forward state or backward adjoint is not finite is
isolated: its input gradients are zeroed (and counted) so that no NaN reaches a shared policy.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import torch
import warp as wp

if TYPE_CHECKING:  # pragma: no cover
    from torchrl_shac.envs.base import WarpEnv


_WP_DEVICES: dict[torch.device, wp.context.Device] = {}


def _wp_device(device: torch.device) -> wp.context.Device:
    dev = _WP_DEVICES.get(device)
    if dev is None:
        dev = _WP_DEVICES[device] = wp.device_from_torch(device)
    return dev


_WP_STREAMS: dict[tuple[int | None, int], wp.Stream] = {}


def warp_stream(stream: torch.cuda.Stream) -> wp.Stream:
    """The Warp wrapper of a torch CUDA stream: one per stream for the life of the process.

    ``wp.stream_from_torch`` registers the stream with Warp, and the wrapper's garbage collection
    unregisters it, which drops what Warp keeps about the stream, its capture included: wrappers
    made and dropped per step during a CUDA graph capture make Warp forget the capture (its end
    then fails, and Warp keeps deferring frees). The cached wrapper also keeps the torch stream
    alive, so its handle is never reused by another stream.
    """
    key = (stream.device.index, int(stream.cuda_stream))
    ws = _WP_STREAMS.get(key)
    if ws is None:
        ws = _WP_STREAMS[key] = wp.stream_from_torch(stream)
    return ws


def warp_view(t: torch.Tensor, grad: torch.Tensor | None = None) -> wp.array:
    """Zero-copy Warp view of a contiguous float32 tensor (its shape kept), with ``grad`` (a
    tensor of the same shape) as its gradient buffer when given.

    A few microseconds, where ``wp.from_torch`` takes 7 us (25 us when it allocates a gradient):
    a step makes about a dozen such views, so this is part of the wrapper's fixed cost per step.
    The view keeps ``t`` and ``grad`` alive.
    """
    if t.dtype != torch.float32 or not t.is_contiguous():
        raise ValueError(f"warp_view needs a contiguous float32 tensor, got {t.dtype}, strides {t.stride()}.")
    dev = _wp_device(t.device)
    g = None
    if grad is not None:
        g = wp.array(ptr=grad.data_ptr(), dtype=wp.float32, shape=tuple(grad.shape), device=dev, copy=False)
        g._tensor = grad
    a = wp.array(ptr=t.data_ptr(), dtype=wp.float32, shape=tuple(t.shape), device=dev, copy=False, grad=g,
                 requires_grad=grad is not None)  # fmt: skip
    a._tensor = t
    return a


def flat_float32(t: torch.Tensor) -> torch.Tensor:
    """``t`` detached, float32, contiguous and flat (no copy when it already is)."""
    t = t.detach()
    if t.dtype != torch.float32:
        t = t.to(torch.float32)
    return t.contiguous().view(-1)


def to_warp(t: torch.Tensor, requires_grad: bool) -> wp.array:
    """Zero-copy flat float32 Warp view of a tensor (detached; contiguous copy if needed), with a
    zero-filled gradient buffer when ``requires_grad``."""
    t = flat_float32(t)
    return warp_view(t, torch.zeros_like(t) if requires_grad else None)


class WarpStepFunction(torch.autograd.Function):
    """``(action, *state, *params) -> (*next_state, *aux, finite)`` through the env's Warp kernels.

    The positional layout is given by ``env.state_keys`` (inputs and outputs) followed by
    ``env.param_keys`` (inputs only) and ``env.aux_keys`` (outputs only); the last output, not
    differentiable, is ``True`` for the worlds whose outputs are all finite. Worlds whose forward
    produced a non-finite output (``ctx.nonfinite``) get zero gradients.
    """

    @staticmethod
    def forward(ctx: Any, env: WarpEnv, action: torch.Tensor, *tensors: torch.Tensor):
        n_state = len(env.state_keys)
        states, params = tensors[:n_state], tensors[n_state:]
        needs = ctx.needs_input_grad[1:] if ctx.needs_input_grad is not None else ()
        record = any(needs)
        outs = env._simulate_tensors(action, states, params, tape_holder=ctx if record else None, needs_grad=needs)
        ctx.env = env
        ctx.shapes = [action.shape] + [t.shape for t in tensors]
        ctx.mark_non_differentiable(outs[-1])
        return outs

    @staticmethod
    def backward(ctx: Any, *grad_outputs: torch.Tensor):
        tape = getattr(ctx, "tape", None)
        if tape is None:
            raise RuntimeError(
                "WarpStepFunction.backward was called twice or without a recorded tape; "
                "pass retain_graph=False and re-simulate if you need a second backward."
            )
        with ctx.env.torch_stream():
            for arr, g in zip(ctx.out_arrays, grad_outputs[:-1], strict=True):  # the last output is the finite mask
                if g is not None:
                    arr.grad._tensor.copy_(g.reshape(-1))
            tape.backward()
        # the gradient buffers are this step's own (see WarpEnv._simulate_tensors): no copy needed
        grads = [
            None if arr is None or arr.grad is None else arr.grad._tensor.view(shape)
            for arr, shape in zip(ctx.in_arrays, ctx.shapes, strict=True)
        ]
        ctx.tape = None
        ctx.in_arrays = ctx.out_arrays = None
        env = ctx.env
        present = [g for g in grads if g is not None]
        bad = ctx.nonfinite | ~env._finite_worlds(present) if present else ctx.nonfinite.clone()
        # unconditional masking: no host sync in the backward pass
        env._count_nonfinite_grad(bad.sum())
        keep = ~bad
        grads = [None if g is None else torch.where(keep.view(-1, *([1] * (g.dim() - 1))), g, 0.0) for g in grads]
        ctx.env = None
        return (None, *grads)
