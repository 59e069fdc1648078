"""Micro-benchmark: the batched BPNN forward against a loop over every pair of modules (Eq. 1).

    python benchmarks/bpnn_forward.py

Prints, for 3 and 10 tasks, microseconds per call of the rollout forward (no grad, batch 8) and
of a training forward + backward (batch 32, one task trainable), each side on the same weights,
and the last line as JSON.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import torch as th

from sb3_erp.common.policies.bpnn import BPNN

# Eq. 1 loop by loop: the tests' reference, from the repository root.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.test_policy import reference_bpnn as loop_forward


def _time(fn, repeats: int) -> float:
    fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats * 1e6


def measure(n_tasks: int, repeats: int = 300) -> dict[str, dict[str, float]]:
    """Both sides on one network of ``n_tasks`` modules, task 0 trainable."""
    net = BPNN(n_tasks, 16, [2, 2, 2], [2 + k % 3 for k in range(n_tasks)])
    for p in net.parameters():
        p.requires_grad_(False)
    for p in net.task_parameters(0):
        p.requires_grad_(True)
    x8, x32 = th.randn(8, 16), th.randn(32, 16)
    assert th.allclose(net(x8, 0), loop_forward(net, x8, 0), atol=1e-5)
    sides = {"batched": net, "loop": lambda x, t: loop_forward(net, x, t)}

    def rollout(forward) -> None:
        with th.no_grad():
            forward(x8, 0)

    def update(forward) -> None:
        net.zero_grad(set_to_none=True)
        forward(x32, 0).sum().backward()

    row = {}
    for name, step in (("rollout", rollout), ("update", update)):
        batched = _time(lambda s=step: s(sides["batched"]), repeats)
        loop = _time(lambda s=step: s(sides["loop"]), repeats)
        row[name] = {"batched_us": round(batched, 1), "loop_us": round(loop, 1), "speedup": round(loop / batched, 2)}
    return row


def main() -> dict:
    th.set_num_threads(1)
    results = {}
    for n_tasks in (3, 10):
        results[f"{n_tasks}_tasks"] = measure(n_tasks)
        print(n_tasks, "tasks:", results[f"{n_tasks}_tasks"])
    print(json.dumps(results))
    return results


if __name__ == "__main__":
    main()
