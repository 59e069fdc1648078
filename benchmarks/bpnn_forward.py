"""Micro-benchmark: the batched BPNN forward against a loop over every pair of modules (Eq. 1).

    python benchmarks/bpnn_forward.py

Prints, for 3 and 10 tasks, microseconds per call of the rollout forward (no grad, batch 8) and
of a training forward + backward (batch 32, one task trainable), each side on the same weights,
and the last line as JSON.
"""

from __future__ import annotations

import json
import time

import torch as th

from sb3_erp.common.bpnn import BPNN


def loop_forward(net: BPNN, x: th.Tensor, task: int) -> th.Tensor:
    """Eq. 1 as a loop over modules and over every ordered pair (m, t)."""
    mods = net.task_modules
    n = net.n_tasks
    act = net.activation
    head = len(net.hidden)
    h = [act(x @ m.own_weight(0).T + m.own_bias(0)) for m in mods]
    for layer in range(1, head):
        new_h = []
        for m in range(n):
            pre = h[m] @ mods[m].own_weight(layer).T + mods[m].own_bias(layer)
            if net.lateral:
                for t in (t for t in range(n) if t != m):
                    pre = pre + h[t] @ mods[m].lateral_weight(layer, t).T + mods[m].lateral_bias(layer, t)
            new_h.append(act(pre))
        h = new_h
    out = h[task] @ mods[task].own_weight(head).T + mods[task].own_bias(head)
    if net.lateral_output:
        for t in (t for t in range(n) if t != task):
            out = out + h[t] @ mods[task].lateral_weight(head, t).T + mods[task].lateral_bias(head, t)
    return out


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
