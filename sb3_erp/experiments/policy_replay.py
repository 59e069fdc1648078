"""Replaying a run's saved policies: Figure 5's paths, the best and final policies re-evaluated."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from sb3_erp.experiments.figures import pyplot, save_figure
from sb3_erp.experiments.stats import BOOTSTRAP_REPS, iqm_interval, sample_std


def evaluation_envs(run: Path, n_envs: int, seed: int) -> list[Any]:
    """Fresh envs of a run's task set for re-running its policies: ``n_envs`` copies a task, the
    envs seeded with ``seed`` (the same goals for every method), a fixed goal kept as the run's
    (``goal: seed`` follows the run's seed, not this one).

    :param run: a run folder.
    :param n_envs: copies per task.
    :param seed: the envs' seed.
    """
    from sb3_erp.experiments.config import read_run_config, resolve_goal
    from sb3_erp.experiments.run import make_envs

    config = read_run_config(run / "config.yml")
    goal = resolve_goal(config)
    config.goal = None if goal is None else list(goal)
    config.n_envs, config.seed = n_envs, seed
    return make_envs(config)


def _best_models(run: Path, episodes: int | None, n_envs: int, seed: int) -> Iterator[tuple[str, Any, Any]]:
    """``(task name, task view, raw env)`` for each task's saved best policy (the view
    normalises the env's raw observations with the task's saved statistics).

    Uses ``best_at_<N>/`` for the smallest saved N >= ``episodes`` when the run saved snapshots,
    else ``best/`` (the best up to the end of the run). Every method sees the same goals (same seed).
    """
    from sb3_erp.mt_ppo import MultiTaskPPOBase

    folder = run / "best"
    if episodes is not None:
        snapshots = sorted((int(p.name.removeprefix("best_at_")), p) for p in run.glob("best_at_*") if p.is_dir())
        later = [p for n, p in snapshots if n >= episodes]
        folder = later[0] if later else folder
    if not folder.is_dir():
        return
    envs = evaluation_envs(run, n_envs, seed)
    for task_file in sorted(folder.glob("*.zip")):
        model = MultiTaskPPOBase.load(task_file)
        view = model.task_policy(task_file.stem)
        yield task_file.stem, view, envs[view.task]


def final_paths(run: Path, episodes: int = 3, seed: int = 12345) -> dict[str, list[dict[str, np.ndarray]]] | None:
    """Fingertip paths of ``episodes`` deterministic episodes per arm with the run's final policies
    (``final_model.zip``), each with its goal; ``None`` without a final model or for envs that
    report no fingertip (non-reacher task sets).

    :param run: a run folder.
    :param episodes: episodes per arm.
    :param seed: seed of the envs (the same goals for every method).
    """
    from sb3_erp.mt_ppo import MultiTaskPPOBase

    if not (run / "final_model.zip").is_file():
        return None
    model = MultiTaskPPOBase.load(run / "final_model.zip")
    paths: dict[str, list[dict[str, np.ndarray]]] = {}
    for name, env in zip(model.task_names, evaluation_envs(run, 1, seed)):
        view = model.task_policy(name)
        obs = env.reset()
        for _ in range(episodes):
            tips, target = [], None
            for _ in range(10_000):
                action, _ = view.predict(obs, deterministic=True)
                obs, _, done, infos = env.step(action)
                if "fingertip" not in infos[0]:
                    return None
                tips.append(infos[0]["fingertip"])
                target = infos[0]["target"]
                if done[0]:
                    break
            paths.setdefault(name, []).append({"path": np.array(tips), "target": np.array(target)})
    return paths


def plot_final_paths(runs: dict[str, dict[int, Path]], out: Path, episodes: int = 3) -> Path | None:
    """Figure 5b: fingertip paths of a few episodes of the final policies, seed 0 of each method
    (rows) and arm (columns), each path ending in a dot, its goal a star of the same colour."""
    plt = pyplot()
    per_method = {m: final_paths(seeds[min(seeds)], episodes) for m, seeds in runs.items()}
    per_method = {m: p for m, p in per_method.items() if p}
    if not per_method:
        return None
    tasks = sorted({t for p in per_method.values() for t in p})
    fig, axes = plt.subplots(len(per_method), len(tasks), figsize=(4 * len(tasks), 4 * len(per_method)), squeeze=False)
    for row, (method, paths) in zip(axes, per_method.items()):
        for ax, task in zip(row, tasks):
            for episode in paths.get(task, []):
                path, target = episode["path"] * 100, episode["target"] * 100
                line = ax.plot(path[:, 0], path[:, 1])[0]
                ax.plot(*path[-1], "o", color=line.get_color())
                ax.plot(*target, "*", color=line.get_color(), markersize=13, markeredgecolor="black")
            ax.add_patch(plt.Circle((0, 0), 21, fill=False, ls=":", color="grey"))
            ax.set_aspect("equal")
            ax.set_xlim(-23, 23)
            ax.set_ylim(-23, 23)
            ax.set_title(f"{method}: {task}", fontsize=10)
    for ax in axes[-1]:
        ax.set_xlabel("x (cm)")
    for ax in axes[:, 0]:
        ax.set_ylabel("y (cm)")
    return save_figure(fig, out / "fig5_final_paths.png")


def rollout_paths(run: Path, episodes: int | None, seed: int = 12345) -> dict[str, dict[str, np.ndarray]] | None:
    """Fingertip paths of one deterministic episode per arm with the run's best policies (see :func:`_best_models`)."""
    paths = {}
    for name, model, env in _best_models(run, episodes, n_envs=1, seed=seed):
        obs = env.reset()
        tips, target = [], None
        for _ in range(50):
            action, _ = model.predict(obs, deterministic=True)
            obs, _, done, infos = env.step(action)
            if "fingertip" not in infos[0]:
                return None  # not a reacher: no paths to draw
            tips.append(infos[0]["fingertip"])
            target = infos[0]["target"]
            if done[0]:
                break
        paths[name] = {"path": np.array(tips), "target": np.array(target)}
    return paths or None


def evaluate_best(
    run: Path, episodes: int | None, deterministic: bool, n_envs: int = 8, per_env: int = 2, seed: int = 12345
) -> dict[str, dict[str, float]]:
    """Each task's best policy re-run for ``n_envs * per_env`` episodes: mean return, final distance, deviation.

    :param run: a run folder.
    :param episodes: which snapshot (see :func:`_best_models`).
    :param deterministic: actions are the policy's mean (``True``) or sampled, as in training.
    :param n_envs: envs per task.
    :param per_env: episodes per env.
    :param seed: env seed (the same goals for every method).
    """
    results = {}
    for name, model, env in _best_models(run, episodes, n_envs=n_envs, seed=seed):
        obs = env.reset()
        finished: list[dict[str, float]] = []
        counts = np.zeros(n_envs, dtype=int)
        while (counts < per_env).any():
            action, _ = model.predict(obs, deterministic=deterministic)
            obs, _, dones, infos = env.step(action)
            for i in np.flatnonzero(dones):
                if counts[i] < per_env and "episode" in infos[i]:
                    finished.append(infos[i]["episode"])
                counts[i] += 1
        results[name] = {
            "return": float(np.mean([e["r"] for e in finished])),
            "distance": float(np.mean([e["distance"] for e in finished])),
            "path_deviation": float(np.mean([e["path_deviation"] for e in finished])),
        }
    return results


def evaluate_final(run: Path, episodes: int = 10, seed: int = 12345) -> dict[str, float] | None:
    """Each task's final policy (``final_model.zip``) with its mean action: the mean return of
    ``episodes`` episodes, by SB3's ``evaluate_policy`` on the task's view; ``None`` if unfinished.

    :param run: a run folder.
    :param episodes: episodes per task.
    :param seed: seed of the evaluation envs (the same for every method).
    """
    from stable_baselines3.common.evaluation import evaluate_policy

    from sb3_erp.mt_ppo import MultiTaskPPOBase

    if not (run / "final_model.zip").is_file():
        return None
    model = MultiTaskPPOBase.load(run / "final_model.zip")
    return {
        name: float(evaluate_policy(model.task_policy(name), env, n_eval_episodes=episodes, deterministic=True)[0])
        for name, env in zip(model.task_names, evaluation_envs(run, 1, seed))
    }


def write_final_eval(
    runs: dict[str, dict[int, Path]], out: Path, episodes: int = 10, bootstrap_reps: int = BOOTSTRAP_REPS
) -> str | None:
    """``final_eval.md``: every method's final policies per task, mean return of ``episodes``
    mean-action episodes, mean ± sample std and IQM [95% bootstrap interval] over seeds.

    :param runs: method -> seed -> run folder.
    :param out: where to write.
    :param episodes: mean-action episodes per task and seed.
    :param bootstrap_reps: bootstrap replications of each interval.
    """
    results = {
        m: [r for run in seeds.values() if (r := evaluate_final(run, episodes)) is not None] for m, seeds in runs.items()
    }
    results = {m: r for m, r in results.items() if r}
    if not results:
        return None
    tasks = sorted({t for r in results.values() for run in r for t in run})
    lines = [
        f"Final policies, mean action, {episodes} episodes per task and seed (SB3's evaluate_policy on each task's view): "
        "mean ± sample std (ddof 1) over seeds, IQM [95% bootstrap interval] (rliable), n seeds.",
        "",
        "| task | " + " | ".join(results) + " |",
        "|---" * (1 + len(results)) + "|",
    ]
    for task in tasks:
        cells = []
        for per_seed in results.values():
            values = np.array([run[task] for run in per_seed if task in run])
            point, lo, hi = iqm_interval(values[:, None], reps=bootstrap_reps)
            cells.append(
                f"{values.mean():.1f} ± {sample_std(values):.1f}, IQM {point:.1f} [{lo:.1f}, {hi:.1f}] (n={len(values)})"
            )
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    (out / "final_eval.md").write_text(text)
    return text


def write_policy_eval(runs: dict[str, dict[int, Path]], out: Path, episodes: int | None = 100_000) -> str | None:
    """The best policies at ``episodes`` re-run with sampled and with mean actions (``policy_eval.md``).

    The paper's metrics average the sampled training and evaluation episodes; this table shows how
    much of the final distance and deviation is the exploration noise of a stochastic policy.

    :param runs: method -> seed -> run folder.
    :param out: where to write.
    :param episodes: the episode count whose best policies are re-run (``None``: the run's end).
    :return: the table, or ``None`` if no run had best policies.
    """
    cells: dict[tuple[str, bool], list[dict[str, float]]] = {}
    for method, seeds in runs.items():
        for run in seeds.values():
            for deterministic in (False, True):
                per_task = evaluate_best(run, episodes, deterministic)
                if per_task:
                    keys = ("return", "distance", "path_deviation")
                    mean = {k: float(np.mean([v[k] for v in per_task.values()])) for k in keys}
                    cells.setdefault((method, deterministic), []).append(mean)
    if not cells:
        return None
    lines = [
        f"Best policies at {episodes:,} episodes (or the run's end) re-run on the same 16 goals per arm, mean over arms, "
        "mean ± sample std (ddof 1) over seeds (n). Distances in cm.",
        "",
        "| method | actions | return | final distance (cm) | deviation (cm) | n |",
        "|---|---|---|---|---|---|",
    ]
    for (method, deterministic), values in cells.items():
        row = [method, "mean (deterministic)" if deterministic else "sampled (as in training)"]
        for key, scale in (("return", 1.0), ("distance", 100.0), ("path_deviation", 100.0)):
            v = np.array([x[key] for x in values]) * scale
            row.append(f"{v.mean():.2f} ± {sample_std(v):.2f}")
        row.append(str(len(values)))
        lines.append("| " + " | ".join(row) + " |")
    text = "\n".join(lines) + "\n"
    (out / "policy_eval.md").write_text(text)
    return text


def plot_paths(runs: dict[str, dict[int, Path]], out: Path, episodes: int | None = 80_000) -> Path | None:
    """Figure 5: end-effector paths and final positions of each arm for each method (seed 0 runs)."""
    plt = pyplot()
    per_method = {m: rollout_paths(seeds[min(seeds)], episodes) for m, seeds in runs.items()}
    per_method = {m: p for m, p in per_method.items() if p}
    if not per_method:
        return None
    tasks = sorted({t for p in per_method.values() for t in p})
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.5 * len(tasks), 4.5), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        for method, paths in per_method.items():
            if task in paths:
                path = paths[task]["path"] * 100
                line = ax.plot(path[:, 0], path[:, 1], label=method)[0]
                ax.plot(*path[-1], "o", color=line.get_color())
                target = paths[task]["target"] * 100
        ax.plot(*target, "*", color="red", markersize=14, label="goal")
        ax.add_patch(plt.Circle((0, 0), 21, fill=False, ls=":", color="grey"))
        ax.set_aspect("equal")
        ax.set_xlim(-23, 23)
        ax.set_ylim(-23, 23)
        ax.set_title(task)
        ax.set_xlabel("x (cm)")
    axes[0, 0].set_ylabel("y (cm)")
    axes[0, 0].legend(loc="lower left", fontsize=8)
    return save_figure(fig, out / "fig5_paths.png")
