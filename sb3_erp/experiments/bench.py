"""``sb3-erp bench``: seconds per multi-task iteration, ours against the naive stock-SB3 loop.

Every side runs in the same process, in alternating blocks of iterations, with torch on one
thread; the last line printed is one JSON object. Our side is timed by part (env stepping, policy forwards during
rollouts, PPO updates, the rest) by wrapping those calls. On the fused path one more, untimed
iteration counts its matrix products (:func:`matmul_shapes`); :func:`arithmetic_floor` times
those products alone, with numpy's ``matmul`` and with the fused path's own dispatch, so the
forward and update time can be read against the floor of the arithmetic they do.
"""

from __future__ import annotations

import json
import math
import resource
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from threadpoolctl import threadpool_limits
from torch.utils._python_dispatch import TorchDispatchMode

from sb3_erp.common.multitask.callbacks import MultiTaskCallback
from sb3_erp.common.multitask.record import IterationRecord
from sb3_erp.experiments.config import DEFAULT_CONFIG, load_config, policy_kwargs
from sb3_erp.experiments.run import build_model, make_envs, make_selector
from sb3_erp.mt_ppo import MultiTaskPPO, algorithm_for
from sb3_erp.mt_ppo.fused import kernels
from sb3_erp.mt_ppo.fused import rollout as fused_rollout


class _StopAfter(MultiTaskCallback):
    def __init__(self, iterations: int) -> None:
        super().__init__()
        self.iterations = iterations

    def _on_iteration_end(self, record: IterationRecord) -> bool:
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


def scaled_config(
    method: str,
    config_path: str | Path,
    tasks: int | None,
    width: int | None,
    batched_evaluation: bool = False,
    laterals: dict[str, int] | None = None,
) -> Any:
    """``method``'s config, with ``width`` x 2 tanh modules if given, and (with ``tasks``) the
    reacher arms cycled 2/3/4-DoF to that many tasks (``--tasks``, ``--width``); with
    ``batched_evaluation``, that option on (``--batched-evaluation``); ``laterals``: BPNN
    keyword arguments added to the policy's (``lateral_sources``, ``lateral_rank``)."""
    overrides: dict[str, Any] = {"batched_evaluation": True} if batched_evaluation else {}
    if width is not None:
        overrides["policy_kwargs"] = f"dict(net_arch=[{width}, {width}], activation_fn=nn.Tanh)"
    config = load_config(config_path, method, overrides)
    if tasks is not None:
        if not all(e.startswith("sb3_erp/Reacher") for e in config.envs):
            raise ValueError("--tasks cycles the reacher arms: use it with a reacher config")
        config.envs = [f"sb3_erp/Reacher{2 + k % 3}DoF-v0" for k in range(tasks)]  # repeats: see scaled_envs
    if laterals:
        config.policy_kwargs = {**policy_kwargs(config), **laterals}
    return config


def scaled_envs(config: Any, vectorized: bool = True) -> tuple[list[Any], list[str] | None]:
    """The config's envs (with repeated arms for ``--tasks``) and distinct task names if needed."""
    from sb3_erp.envs import make_reacher_tasks

    if len(set(config.envs)) == len(config.envs):
        return make_envs(config, vectorized=vectorized), None
    dofs = [int(e.split("Reacher")[1][0]) for e in config.envs]
    envs = make_reacher_tasks(n_envs=config.n_envs, seed=config.seed, dofs=dofs, vectorized=vectorized)
    return envs, [f"task{k}_{d}dof" for k, d in enumerate(dofs)]


class _Ours:
    """Our side: a config's method in the main loop (no jumpstart: every iteration steps all tasks)."""

    def __init__(
        self,
        method: str,
        config_path: str | Path = DEFAULT_CONFIG,
        fused: bool = True,
        warmup: int = 3,
        tasks: int | None = None,
        width: int | None = None,
        batched_evaluation: bool = False,
        laterals: dict[str, int] | None = None,
    ) -> None:
        self.config = scaled_config(method, config_path, tasks, width, batched_evaluation, laterals)
        envs, names = scaled_envs(self.config)
        overrides: dict[str, Any] = {"fused": fused, "task_names": names}
        if algorithm_for(self.config.policy) is MultiTaskPPO:
            overrides["jumpstart_iterations"] = 0
        self.model = build_model(self.config, envs, **overrides)
        self.done = 0
        self.elapsed, self.iterations, self.steps = 0.0, 0, 0
        self.run(warmup)
        self.parts = {"env": 0.0, "forward": 0.0, "update": 0.0}
        for env in self.model.task_envs:
            _timed(env, "step", self.parts, "env")
        _timed(self.model.policy, "forward", self.parts, "forward")  # SB3's rollouts (fused=False)
        _timed(fused_rollout, "dense_forward", self.parts, "forward")  # fused rollouts
        # Batched evaluation: the shared hidden layers, then each task's head.
        _timed(fused_rollout, "hidden_forward", self.parts, "forward")
        _timed(fused_rollout, "head_forward", self.parts, "forward")
        _timed(self.model, "train", self.parts, "update")  # MTPPO's: the joint update
        self.elapsed, self.iterations, self.steps = 0.0, 0, 0  # the warm-up does not count

    def run(self, iterations: int) -> None:
        steps = self.model.num_timesteps
        start = time.perf_counter()
        self.done += iterations
        callback = [make_selector(self.config), _StopAfter(self.done)]
        self.model.learn(10**12, callback=callback, reset_num_timesteps=self.model.num_timesteps == 0)
        self.elapsed += time.perf_counter() - start
        self.iterations += iterations
        self.steps += self.model.num_timesteps - steps

    def result(self) -> dict[str, float]:
        n = self.iterations
        per = {k: v / n for k, v in self.parts.items()}
        per["other"] = self.elapsed / n - sum(per.values())
        return {
            "seconds_per_iteration": self.elapsed / n,
            "env_steps_per_second": self.steps / self.elapsed,
            **{f"{k}_seconds_per_iteration": v for k, v in per.items()},
        }


def matmul_shapes(ours: _Ours, iterations: int = 1) -> Counter[tuple[tuple[int, ...], tuple[int, ...]]]:
    """The fused path's matrix products over ``iterations`` more (untimed) iterations of ``ours``:
    ``{(a.shape, b.shape): calls per iteration}``, counted at :func:`kernels.matmul`."""
    shapes: Counter[tuple[tuple[int, ...], tuple[int, ...]]] = Counter()
    original = kernels.matmul

    def counting(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        shapes[(a.shape, b.shape)] += 1
        return original(a, b)

    kernels.matmul = counting  # type: ignore[assignment]
    try:
        ours.run(iterations)
    finally:
        kernels.matmul = original  # type: ignore[assignment]
    return Counter({k: v / iterations for k, v in shapes.items()})  # type: ignore[misc]


class _TorchMatmuls(TorchDispatchMode):
    """Counts the shapes of torch's matrix products (``mm``, ``addmm``, ``bmm``, forward and
    backward) run under it: ``{(a.shape, b.shape): calls}``."""

    def __init__(self) -> None:
        super().__init__()
        self.shapes: Counter[tuple[tuple[int, ...], tuple[int, ...]]] = Counter()

    def __torch_dispatch__(self, func: Any, types: Any, args: Any = (), kwargs: Any = None) -> Any:
        aten = th.ops.aten
        if func in (aten.mm.default, aten.bmm.default):
            self.shapes[(tuple(args[0].shape), tuple(args[1].shape))] += 1
        elif func is aten.addmm.default:
            self.shapes[(tuple(args[1].shape), tuple(args[2].shape))] += 1
        return func(*args, **(kwargs or {}))


def update_matmul_shapes(ours: _Ours) -> Counter[tuple[tuple[int, ...], tuple[int, ...]]]:
    """The torch update's matrix products in one more (untimed) iteration of ``ours``."""
    model = ours.model
    names = [n for n in ("train",) if n in vars(model)]
    counter = _TorchMatmuls()
    originals = {n: getattr(model, n) for n in names}

    def counted(original: Any) -> Any:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            with counter:
                return original(*args, **kwargs)

        return wrapper

    for name in names:
        setattr(model, name, counted(originals[name]))
    try:
        ours.run(1)
    finally:
        for name in names:
            setattr(model, name, originals[name])
    return counter.shapes


def torch_matmul_seconds(shapes: Counter[tuple[tuple[int, ...], tuple[int, ...]]], repeats: int = 5) -> dict[str, float]:
    """The arithmetic of ``shapes`` and the time torch's float32 ``matmul`` takes for it alone, on
    the threads the bench runs with: each shape timed ``repeats`` times on random tensors."""
    generator = th.Generator().manual_seed(0)
    flops, seconds = 0.0, 0.0
    for (a_shape, b_shape), calls in shapes.items():
        a, b = th.randn(a_shape, generator=generator), th.randn(b_shape, generator=generator)
        th.matmul(a, b)
        start = time.perf_counter()
        for _ in range(repeats):
            th.matmul(a, b)
        seconds += calls * (time.perf_counter() - start) / repeats
        flops += calls * matmul_flops(a_shape, b_shape)
    return {"update_gflop_per_iteration": flops / 1e9, "update_matmul_seconds_per_iteration": seconds}


def matmul_flops(a: tuple[int, ...], b: tuple[int, ...]) -> int:
    """Floating-point operations of ``np.matmul`` of arrays of shapes ``a`` and ``b`` (2 per multiply-add)."""
    batch = np.broadcast_shapes(a[:-2], b[:-2])
    return 2 * math.prod(batch) * a[-2] * a[-1] * b[-1]


def arithmetic_floor(shapes: Counter[tuple[tuple[int, ...], tuple[int, ...]]], repeats: int = 20) -> dict[str, float]:
    """An iteration's matrix arithmetic and the time numpy's float32 ``matmul`` takes for it alone:
    each shape timed on contiguous random arrays, ``repeats`` times, times its calls per iteration."""
    rng = np.random.default_rng(0)
    flops = 0.0
    seconds = {"numpy": 0.0, "dispatch": 0.0}
    for (a_shape, b_shape), calls in shapes.items():
        a = rng.standard_normal(a_shape, dtype=np.float32)
        b = rng.standard_normal(b_shape, dtype=np.float32)
        for name, product in (("numpy", np.matmul), ("dispatch", kernels.matmul)):
            product(a, b)
            start = time.perf_counter()
            for _ in range(repeats):
                product(a, b)
            seconds[name] += calls * (time.perf_counter() - start) / repeats
        flops += calls * matmul_flops(a_shape, b_shape)
    return {
        "matmul_gflop_per_iteration": flops / 1e9,
        "numpy_matmul_seconds_per_iteration": seconds["numpy"],
        # The same products through kernels.matmul (torch's GEMM for the large ones), alone.
        "dispatch_matmul_seconds_per_iteration": seconds["dispatch"],
    }


class _Naive:
    """The naive stock-SB3 loop of ``sb3_erp/experiments/naive.py`` for the same task set: one PPO per
    task, or for MTPPO (``SharedMlpPolicy``) one PPO over every task's envs."""

    def __init__(
        self,
        method: str,
        config_path: str | Path = DEFAULT_CONFIG,
        warmup: int = 3,
        tasks: int | None = None,
        width: int | None = None,
    ) -> None:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
        from sb3_erp.experiments.naive import NaiveMTPPO, NaiveMultiTask

        config = scaled_config(method, config_path, tasks, width)
        envs = scaled_envs(config, vectorized=False)[0]
        shared = config.policy == "SharedMlpPolicy"
        self.naive = NaiveMTPPO(config, envs=envs) if shared else NaiveMultiTask(config=config, envs=envs)
        for _ in range(warmup):
            self.naive.iteration()
        self.elapsed, self.iterations = 0.0, 0

    def run(self, iterations: int) -> None:
        start = time.perf_counter()
        for _ in range(iterations):
            self.naive.iteration()
        self.elapsed += time.perf_counter() - start
        self.iterations += iterations

    def result(self) -> dict[str, float]:
        return {"seconds_per_iteration": self.elapsed / self.iterations}


def bench(
    method: str = "erp-bpnn",
    iterations: int = 50,
    naive: bool = True,
    unfused: bool = False,
    blocks: int = 5,
    config: str | Path = DEFAULT_CONFIG,
    tasks: int | None = None,
    width: int | None = None,
    batched_evaluation: bool = False,
    warmup: int = 3,
    lateral_sources: int | None = None,
    lateral_rank: int | None = None,
    threads: int = 1,
) -> dict[str, Any]:
    """Run every side and return the figures (also printed as JSON by the CLI).

    The sides run in alternating blocks of ``iterations / blocks`` iterations (ours, unfused,
    naive, ours, ...), so that a slow spell of a noisy machine falls on all of them alike.

    :param method: config entry to benchmark.
    :param iterations: timed iterations of each side.
    :param naive: also time the naive loop.
    :param unfused: also time our code with SB3's own ``collect_rollouts`` and ``train`` (``fused=False``).
    :param blocks: number of alternating blocks.
    :param config: the hyperparameter file holding ``method`` (any shipped task set).
    :param tasks: that many tasks, the reacher arms cycled (a reacher config only).
    :param width: modules of ``width`` x 2 units (tanh) instead of the config's.
    :param batched_evaluation: our side with ``batched_evaluation`` on.
    :param warmup: untimed iterations of each side first.
    :param lateral_sources: our side's BPNN with subset laterals (``lateral_sources=k``).
    :param lateral_rank: our side's BPNN with low-rank laterals (``lateral_rank=r``).
    :param threads: torch's and numpy's threads (a run's ``threads``; default 1, as runs train).
    """
    th.set_num_threads(threads)
    threadpool_limits(threads)  # numpy's BLAS as torch's, as runs train (sb3_erp.experiments.run.train)
    result: dict[str, Any] = {"method": method, "config": Path(config).name, "iterations": iterations, "threads": threads}
    if tasks is not None or width is not None:
        result.update(tasks=tasks, width=width)
    if batched_evaluation:
        result["batched_evaluation"] = True
    laterals = {k: v for k, v in (("lateral_sources", lateral_sources), ("lateral_rank", lateral_rank)) if v is not None}
    result.update(laterals)
    scale = dict(warmup=warmup, tasks=tasks, width=width, batched_evaluation=batched_evaluation, laterals=laterals)
    ours = _Ours(method, config, **scale)  # type: ignore[arg-type]
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    sides: dict[str, Any] = {"": ours}
    if unfused:
        sides["unfused_"] = _Ours(method, config, fused=False, **scale)  # type: ignore[arg-type]
    if naive:
        sides["naive_"] = _Naive(method, config, warmup=warmup, tasks=tasks, width=width)
    blocks = max(1, min(blocks, iterations))
    sizes = [iterations // blocks + (1 if b < iterations % blocks else 0) for b in range(blocks)]
    for size in sizes:
        for side in sides.values():
            side.run(size)
    for prefix, side in sides.items():
        result.update({f"{prefix}{k}": v for k, v in side.result().items()})
    if ours.model.uses_fused_path and not ours.model._needs_options_update():
        result.update(_floor_figures(ours, result))
    else:
        result.update(_update_figures(ours, result))
    result.update(_budget_figures(ours, result))
    # Our side alone: its peak over the whole bench when nothing else ran in the process, else
    # the peak once it was built and warmed up (before the other sides were made).
    alone = len(sides) == 1
    result["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 if alone else rss
    if naive:
        result["speedup"] = result["naive_seconds_per_iteration"] / result["seconds_per_iteration"]
    return result


def _floor_figures(ours: _Ours, result: dict[str, Any]) -> dict[str, float]:
    """The forward and update time against the arithmetic they do, and against numpy's float32
    matmul doing that arithmetic alone: how close the fused path is to its floor."""
    floor = arithmetic_floor(matmul_shapes(ours))
    compute = result["forward_seconds_per_iteration"] + result["update_seconds_per_iteration"]
    return {
        **floor,
        "achieved_gflops": floor["matmul_gflop_per_iteration"] / compute,
        "numpy_matmul_gflops": floor["matmul_gflop_per_iteration"] / floor["numpy_matmul_seconds_per_iteration"],
        "fraction_of_numpy_matmul": floor["numpy_matmul_seconds_per_iteration"] / compute,
        "fraction_of_dispatch_matmul": floor["dispatch_matmul_seconds_per_iteration"] / compute,
    }


def _update_figures(ours: _Ours, result: dict[str, Any]) -> dict[str, float]:
    """The torch update's arithmetic rate against torch's matmul of the same shapes alone."""
    floor = torch_matmul_seconds(update_matmul_shapes(ours))
    update = result["update_seconds_per_iteration"]
    gflop = floor["update_gflop_per_iteration"]
    return {
        **floor,
        "update_gflops": gflop / update,
        "update_matmul_gflops": gflop / floor["update_matmul_seconds_per_iteration"],
        "update_fraction_of_matmul": floor["update_matmul_seconds_per_iteration"] / update,
    }


def _budget_figures(ours: _Ours, result: dict[str, Any]) -> dict[str, float]:
    """A run's hours at the config's step budget at this speed (the main loop's; no evaluation)."""
    if ours.config.n_timesteps is None or not ours.steps:
        return {}
    steps_per_iteration = ours.steps / ours.iterations
    return {"budget_hours": ours.config.n_timesteps / steps_per_iteration * result["seconds_per_iteration"] / 3600}


def main(
    method: str,
    iterations: int,
    naive: bool = True,
    unfused: bool = False,
    config: str | Path = DEFAULT_CONFIG,
    tasks: int | None = None,
    width: int | None = None,
    batched_evaluation: bool = False,
    warmup: int = 3,
    lateral_sources: int | None = None,
    lateral_rank: int | None = None,
    threads: int = 1,
) -> int:
    result = bench(
        method,
        iterations,
        naive,
        unfused,
        config=config,
        tasks=tasks,
        width=width,
        batched_evaluation=batched_evaluation,
        warmup=warmup,
        lateral_sources=lateral_sources,
        lateral_rank=lateral_rank,
        threads=threads,
    )
    for key, value in result.items():
        print(f"{key:>40}: {value:.4f}" if isinstance(value, float) else f"{key:>40}: {value}")
    print(json.dumps(result))
    return 0
