"""``sb3-erp record RUN``: videos of a run's saved policies, one file per task.

Each task is played by its own head with its own normalisation (the model's task view, raw
observations in, mean actions), in an env of the run's config made to render ``rgb_array``
frames offscreen (MuJoCo with ``MUJOCO_GL=egl`` when unset: no display or GPU needed). The
reachers are filmed from above, the goal is the red sphere. Videos are written as SB3's
``VecVideoRecorder`` writes them (moviepy), GIFs with imageio.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.error import DependencyNotInstalled

FORMATS = ("mp4", "gif")


def render_envs(config: Any, seed: int, size: int = 320) -> list[Any]:
    """One VecEnv per task of ``config`` (one copy each) that renders ``rgb_array`` frames.

    :param config: the run's :class:`~sb3_erp.experiments.config.TrainConfig`.
    :param seed: the envs' seed.
    :param size: frame width and height of the reachers, in pixels.
    """
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_erp.envs import REACHER_DOFS, TASK_SEED_STRIDE, make_reacher_tasks, monitor_kwargs, reacher_id
    from sb3_erp.envs.reacher import TOP_DOWN_CAMERA_CONFIG
    from sb3_erp.experiments.config import resolve_goal

    reachers = {reacher_id(d): d for d in REACHER_DOFS}
    if all(env_id in reachers for env_id in config.envs):
        goal = resolve_goal(config)
        kwargs: dict[str, Any] = {
            "render_mode": "rgb_array",
            "default_camera_config": TOP_DOWN_CAMERA_CONFIG,
            "width": size,
            "height": size,
        }
        if goal is not None:
            kwargs["goal"] = goal
        return make_reacher_tasks(n_envs=1, seed=seed, dofs=[reachers[e] for e in config.envs], env_kwargs=kwargs)
    return [
        make_vec_env(
            env_id,
            n_envs=1,
            seed=seed + k * TASK_SEED_STRIDE,
            env_kwargs={"render_mode": "rgb_array"},
            monitor_kwargs=monitor_kwargs(env_id),
        )
        for k, env_id in enumerate(config.envs)
    ]


def play(view: Any, env: Any, episodes: int) -> list[np.ndarray]:
    """The frames of ``episodes`` episodes of ``view`` (a task view) acting with its mean action in ``env``.

    :param view: ``model.task_policy(task)``.
    :param env: a one-copy VecEnv of the task that renders ``rgb_array``.
    :param episodes: episodes to play.
    """
    obs = env.reset()
    try:
        frame = env.render()
    except DependencyNotInstalled as exc:
        from sb3_erp.experiments.errors import MissingExtraError

        raise MissingExtraError(
            f"rendering task {view.task_name} needs a package that is not installed ({exc}): "
            'pip install "sb3-erp[render]" installs what every shipped task set renders with'
        ) from None
    if frame is None:
        raise ValueError(f"the env of task {view.task_name} renders no rgb_array frames")
    frames = [frame]
    done = 0
    while done < episodes:
        action, _ = view.predict(obs, deterministic=True)
        obs, _, dones, _ = env.step(action)
        done += int(dones.sum())
        frames.append(env.render())
    return frames


def write(frames: list[np.ndarray], path: Path, fps: int) -> Path:
    """Write ``frames`` as an mp4 (moviepy, as SB3's ``VecVideoRecorder``) or a GIF (imageio).

    :param frames: ``(height, width, 3)`` uint8 frames.
    :param path: the file; its suffix picks the format.
    :param fps: frames per second.
    """
    if path.suffix == ".gif":
        import imageio.v2 as imageio

        imageio.mimsave(path, frames, duration=1000 / fps, loop=0)
    else:
        from moviepy.video.io.ImageSequenceClip import ImageSequenceClip

        ImageSequenceClip(frames, fps=fps).write_videofile(str(path), logger=None)
    return path


def record(
    run: str | Path,
    task: str = "all",
    model: str = "final",
    episodes: int = 2,
    fmt: str = "mp4",
    out: str | Path | None = None,
    seed: int = 12345,
    together: bool = False,
    size: int = 320,
) -> list[Path]:
    """Record ``episodes`` episodes of each task of the run in ``run`` (see the module docstring).

    :param run: a run folder (``config.yml`` and ``final_model.zip`` or ``best/``).
    :param task: a task name, or ``"all"``.
    :param model: ``"final"`` (``final_model.zip``) or ``"best"`` (each task's ``best/<task>.zip``).
    :param episodes: episodes per task.
    :param fmt: ``"mp4"`` or ``"gif"``.
    :param out: folder of the files (default ``<run>/videos``).
    :param seed: seed of the envs (their goals and starts).
    :param together: one file with the tasks side by side (``<model>_all.<fmt>``; a task whose
        episodes end first holds its last frame), instead of one file per task.
    :param size: frame size of the reachers, in pixels.
    :return: the files written.
    """
    os.environ.setdefault("MUJOCO_GL", "egl")
    from sb3_erp.experiments.config import ConfigError, read_run_config
    from sb3_erp.mt_ppo import MultiTaskPPOBase

    run = Path(run)
    if fmt not in FORMATS:
        raise ConfigError(f"format must be one of {FORMATS}, got {fmt!r}")
    if model not in ("final", "best"):
        raise ConfigError(f"model must be 'final' or 'best', got {model!r}")
    if not (run / "config.yml").is_file():
        raise ConfigError(f"{run}: no config.yml, so not a run folder")
    config = read_run_config(run / "config.yml")
    envs = render_envs(config, seed, size)
    final = run / "final_model.zip"
    if model == "final" and not final.is_file():
        raise ConfigError(f"{run}: no final_model.zip (the run has not finished); record --model best instead")
    loaded = MultiTaskPPOBase.load(final) if model == "final" else None
    names = loaded.task_names if loaded is not None else sorted(p.stem for p in (run / "best").glob("*.zip"))
    if task != "all":
        if task not in names:
            raise ConfigError(f"{run}: no task {task!r}; the tasks are {names}")
        names = [task]
    out = Path(out) if out is not None else run / "videos"
    out.mkdir(parents=True, exist_ok=True)
    clips, fps = {}, 30
    for name in names:
        policy = loaded if loaded is not None else MultiTaskPPOBase.load(run / "best" / f"{name}.zip")
        view = policy.task_policy(name)
        env = envs[view.task]
        fps = int(env.get_attr("metadata")[0].get("render_fps", 30))
        clips[name] = play(view, env, episodes)
    if not together:
        return [write(frames, out / f"{name}_{model}.{fmt}", fps) for name, frames in clips.items()]
    length = max(len(frames) for frames in clips.values())
    height = max(frames[0].shape[0] for frames in clips.values())

    def frame(frames: list[np.ndarray], t: int) -> np.ndarray:
        image = frames[min(t, len(frames) - 1)]
        return np.pad(image, ((0, height - image.shape[0]), (0, 0), (0, 0)))

    joined = [np.concatenate([frame(frames, t) for frames in clips.values()], axis=1) for t in range(length)]
    return [write(joined, out / f"{model}_all.{fmt}", fps)]
