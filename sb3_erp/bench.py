"""``sb3-erp bench``: seconds per multi-task iteration, ours against the naive stock-SB3 loop.

Both run in the same process, one after the other, with torch on one thread; the last line
printed is one JSON object. Our side is timed by part (env stepping, policy forwards during
rollouts, PPO updates, the rest) by wrapping those calls.
"""

from __future__ import annotations

import json
import resource
import sys
import time
from pathlib import Path
from typing import Any

import torch as th

from sb3_erp.common import fused_rollout
from sb3_erp.common.callbacks import MultiTaskCallback
from sb3_erp.config import DEFAULT_CONFIG, load_config
from sb3_erp.mt_ppo import MultiTaskPPO
from sb3_erp.run import make_envs, make_selector, model_kwargs


class _StopAfter(MultiTaskCallback):
    def __init__(self, iterations: int) -> None:
        super().__init__()
        self.iterations = iterations

    def _on_iteration_end(self, record: dict[str, Any]) -> bool:
        return record["iteration"] < self.iterations


def _timed(obj: Any, name: str, bucket: dict[str, float], key: str) -> None:
    original = getattr(obj, name)

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        start = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            bucket[key] += time.perf_counter() - start

    setattr(obj, name, wrapper)


def bench_ours(
    method: str, iterations: int, config_path: str | Path = DEFAULT_CONFIG, warmup: int = 3, fused: bool = True
) -> dict[str, float]:
    """Main-loop iterations of the paper's configuration (no jumpstart: every iteration steps all tasks)."""
    config = load_config(config_path, method)
    kwargs = model_kwargs(config)
    kwargs["jumpstart_iterations"] = 0
    kwargs["fused"] = fused
    model = MultiTaskPPO(config.policy, make_envs(config), **kwargs)
    model.learn(10**12, callback=[make_selector(config), _StopAfter(warmup)])
    parts = {"env": 0.0, "forward": 0.0, "update": 0.0}
    for env in model.task_envs:
        _timed(env, "step", parts, "env")
    _timed(model.policy, "forward", parts, "forward")  # SB3's rollouts (fused=False)
    _timed(fused_rollout, "dense_forward", parts, "forward")  # fused rollouts
    _timed(model, "train", parts, "update")
    steps = model.num_timesteps
    start = time.perf_counter()
    model.learn(10**12, callback=[make_selector(config), _StopAfter(warmup + iterations)], reset_num_timesteps=False)
    elapsed = time.perf_counter() - start
    per = {k: v / iterations for k, v in parts.items()}
    per["other"] = elapsed / iterations - sum(per.values())
    return {
        "seconds_per_iteration": elapsed / iterations,
        "env_steps_per_second": (model.num_timesteps - steps) / elapsed,
        **{f"{k}_seconds_per_iteration": v for k, v in per.items()},
    }


def bench_naive(iterations: int, warmup: int = 3) -> dict[str, float]:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from benchmarks.naive import NaiveMultiTask

    naive = NaiveMultiTask()
    for _ in range(warmup):
        naive.iteration()
    start = time.perf_counter()
    for _ in range(iterations):
        naive.iteration()
    return {"naive_seconds_per_iteration": (time.perf_counter() - start) / iterations}


def bench(method: str = "erp-bpnn", iterations: int = 50, naive: bool = True, unfused: bool = False) -> dict[str, Any]:
    """Run both sides and return the figures (also printed as JSON by the CLI).

    :param method: config entry to benchmark.
    :param iterations: timed iterations of each side.
    :param naive: also time the naive loop.
    :param unfused: also time our code with SB3's own ``collect_rollouts`` and ``train`` (``fused=False``).
    """
    th.set_num_threads(1)
    result: dict[str, Any] = {"method": method, "iterations": iterations}
    result.update(bench_ours(method, iterations))
    result["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if unfused:
        plain = bench_ours(method, iterations, fused=False)
        result.update({f"unfused_{k}": v for k, v in plain.items()})
    if naive:
        result.update(bench_naive(iterations))
        result["speedup"] = result["naive_seconds_per_iteration"] / result["seconds_per_iteration"]
    return result


def main(method: str, iterations: int, naive: bool = True, unfused: bool = False) -> int:
    result = bench(method, iterations, naive, unfused)
    for key, value in result.items():
        print(f"{key:>40}: {value:.4f}" if isinstance(value, float) else f"{key:>40}: {value}")
    print(json.dumps(result))
    return 0
