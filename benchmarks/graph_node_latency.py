"""What one small Warp kernel costs inside a CUDA graph, forward and adjoint (a design probe).

A solver that spreads a world's substep over threads (one per body, a launch per tree level)
trades the one-thread-per-world kernel's long dependent chain for many short launches. Whether
that pays depends on what a short, dependent launch costs once the host is out of the way. This
script measures it: a chain of ``--kernels`` launches, each with ``worlds x bodies`` threads that
read the previous launch's spatial matrix and vector and write new ones (the work of one
articulated-body step: a 6x6 matrix-vector product, an outer-product update), recorded on a
``wp.Tape`` with a fresh array per launch, then captured in one CUDA graph forward only and
forward + backward, and replayed.

Usage (a GPU machine; the CPU has no graphs)::

    python benchmarks/graph_node_latency.py --kernels 200 --threads 64 576 1408 --device cuda:0 \
        --out docs/data/graph_node_latency.json
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import warp as wp


@wp.kernel
def _link(
    M_in: wp.array(dtype=wp.spatial_matrix),
    v_in: wp.array(dtype=wp.spatial_vector),
    parent: wp.array(dtype=wp.int32),
    M_out: wp.array(dtype=wp.spatial_matrix),
    v_out: wp.array(dtype=wp.spatial_vector),
):
    i = wp.tid()
    p = parent[i]
    M = M_in[i]
    v = v_in[p]
    u = M @ v
    d = 1.0 / (1.0 + wp.dot(u, u))
    M_out[i] = M - wp.outer(u, u) * (0.01 * d)
    v_out[i] = v + u * (0.1 * d)


def measure(n_kernels: int, threads: int, device: str, replays: int) -> dict:
    """Seconds per launch of the chain, forward-only and forward + backward, replayed from graphs."""
    rng = np.random.default_rng(0)
    eye = np.tile(np.eye(6, dtype=np.float32), (threads, 1, 1)) + 0.01 * rng.standard_normal((threads, 6, 6)).astype(
        np.float32
    )
    parent = wp.array(rng.integers(0, threads, threads).astype(np.int32), device=device)
    Ms = [wp.array(eye, dtype=wp.spatial_matrix, device=device, requires_grad=True)]
    vs = [wp.array(rng.standard_normal((threads, 6)).astype(np.float32), dtype=wp.spatial_vector, device=device,
                   requires_grad=True)]  # fmt: skip
    for _ in range(n_kernels):
        Ms.append(wp.zeros_like(Ms[0], requires_grad=True))
        vs.append(wp.zeros_like(vs[0], requires_grad=True))

    def forward():
        for k in range(n_kernels):
            wp.launch(_link, dim=threads, inputs=[Ms[k], vs[k], parent], outputs=[Ms[k + 1], vs[k + 1]], device=device)

    forward()  # compile
    wp.synchronize_device(device)
    tape = wp.Tape()
    with wp.ScopedCapture(device=device) as cap_fwd:
        forward()
    with wp.ScopedCapture(device=device) as cap_both:
        with tape:
            forward()
        vs[-1].grad.fill_(1.0)
        tape.backward()
    out = {"kernels": n_kernels, "threads": threads}
    for label, graph in (("forward", cap_fwd.graph), ("forward_backward", cap_both.graph)):
        wp.capture_launch(graph)
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        for _ in range(replays):
            wp.capture_launch(graph)
        wp.synchronize_device(device)
        out[f"{label}_us_per_kernel"] = (time.perf_counter() - t0) / replays / n_kernels * 1e6
    g = vs[0].grad.numpy()
    out["grad_finite"] = bool(np.isfinite(g).all())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kernels", type=int, default=200)
    ap.add_argument("--threads", type=int, nargs="+", default=[64, 576, 1408])
    ap.add_argument("--replays", type=int, default=20)
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    wp.init()
    if not wp.get_device(a.device).is_cuda:
        raise SystemExit(f"--device {a.device}: CUDA graphs need a CUDA device")
    rows = [measure(a.kernels, t, a.device, a.replays) for t in a.threads]
    for r in rows:
        print(json.dumps(r))
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"device": wp.get_device(a.device).name, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
