"""Building metaworld's envs: the import with its install hint, one benchmark shared by the copies."""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Iterator
from typing import Any

INSTALL_HINT = 'install it with `pip install "sb3-erp[metaworld]"`'


def import_metaworld() -> Any:
    try:
        import metaworld
    except ImportError as exc:
        raise ImportError(f"Meta-World tasks need the metaworld package ({exc}): {INSTALL_HINT}") from None
    return metaworld


@functools.cache
def _benchmark(mt1: type, name: str, seed: int) -> Any:
    return mt1(name, seed=seed)


@contextlib.contextmanager
def shared_benchmarks() -> Iterator[None]:
    """While ``gym.make("Meta-World/MT1", ...)`` runs, metaworld's ``MT1(name, seed)`` comes from a
    cache: building it draws the task's 50 goals by resetting an env 50 times (1.7 s a copy here),
    and for a given seed it is always the same (metaworld seeds and restores numpy's global
    generator around the draws), so every copy of a task can share one."""
    metaworld = import_metaworld()
    original = metaworld.MT1

    def cached(env_name: str, seed: int | None = None) -> Any:
        return original(env_name, seed=seed) if seed is None else _benchmark(original, env_name, seed)

    metaworld.MT1 = cached
    try:
        yield
    finally:
        metaworld.MT1 = original


class FastUnavailable(Exception):
    """A Meta-World task :class:`~sb3_erp.envs.vec_metaworld.MetaWorldVecEnv` cannot reproduce."""
