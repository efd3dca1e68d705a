"""Helpers shared by the benchmarks: median timing and the critic-update batch."""

from __future__ import annotations

import statistics
import time

import torch


def median_time(fn, repeats: int, clock=time.perf_counter) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls, after one warm-up call
    (QNode construction, transpiling, caches). ``clock=time.process_time`` measures this process's
    CPU time instead, which other jobs on a shared machine disturb less."""
    fn()
    times = []
    for _ in range(repeats):
        t = clock()
        fn()
        times.append(clock() - t)
    return statistics.median(times)


def critic_batch(circuit, n_inputs: int, seed: int = 0):
    """Inputs ``x [n_inputs, input_dim]`` and weights, both requiring gradients, as in a critic update."""
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(n_inputs, circuit.input_dim, generator=gen, requires_grad=True)
    w = (torch.rand(circuit.weight_shape, generator=gen) * 6.28).requires_grad_()
    return x, w


def timed_update(backend, method, circuit, n_inputs: int, repeats: int, clock=time.perf_counter) -> tuple[float, int]:
    """``(median seconds, circuits)`` of one critic update (forward + backward of ``n_inputs`` inputs)."""
    x, w = critic_batch(circuit, n_inputs)

    def step():
        x.grad = w.grad = None
        backend.expvals(circuit, x, w, method).sum().backward()

    seconds = median_time(step, repeats, clock)
    backend.stats.reset()
    step()
    return seconds, backend.stats.circuits
