"""Do two installs of Meta-World (versions of metaworld, MuJoCo, gymnasium) give the same MT10
episodes? Record action sequences in one, replay them in the other, compare what comes back.

    # in the environment sb3-erp runs on (metaworld 3.1, its MuJoCo):
    python docs/results/env_versions.py record /tmp/ours.npz
    # in another (e.g. TOPPO's: metaworld 3.0.0, mujoco 3.7.0, gymnasium 1.2.3):
    python docs/results/env_versions.py replay /tmp/ours.npz /tmp/theirs.npz
    python docs/results/env_versions.py compare /tmp/ours.npz /tmp/theirs.npz

``record`` steps metaworld's own envs (``make_metaworld_tasks(..., fast=False)``), ``copies``
copies of every MT10 task for ``steps`` steps (500-step episodes, a new goal variation each),
with metaworld's scripted policy of the task plus Gaussian noise (sd 0.1), so the arm reaches,
grasps and pushes the objects; ``replay`` builds the same envs with the same seeds and steps them
with the recorded actions, open loop. Both save every observation, reward and per-step success.
``compare`` prints, task by task, whether the two are equal bit for bit and, where not, the first
step that differs, the largest differences and the episodes' successes in each.
"""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import version

import numpy as np

from sb3_erp.envs import metaworld as mw

SEED = 2026


def _envs(copies: int) -> list:
    return mw.make_metaworld_tasks("MT10", n_envs=copies, seed=SEED, fast=False)


def _step_all(venv, actions_of) -> dict[str, np.ndarray]:
    obs = venv.reset()
    out: dict[str, list] = {"obs": [obs.copy()], "reward": [], "success": [], "actions": []}
    t = 0
    while True:
        actions = actions_of(t, obs)
        if actions is None:
            break
        obs, rewards, _, infos = venv.step(actions)
        out["actions"].append(actions)
        out["obs"].append(obs.copy())
        out["reward"].append(rewards.astype(np.float64))
        out["success"].append([info["success"] for info in infos])
        t += 1
    return {k: np.asarray(v) for k, v in out.items()}


def record(path: str, copies: int, steps: int) -> None:
    from metaworld.policies import ENV_POLICY_MAP

    rng = np.random.default_rng(SEED)
    data: dict[str, np.ndarray] = {}
    for venv, name in zip(_envs(copies), mw.task_names("MT10")):
        expert = ENV_POLICY_MAP[name]()

        def act(t, obs, expert=expert):
            if t == steps:
                return None
            planned = np.stack([expert.get_action(o) for o in obs])
            return np.clip(planned + rng.normal(0.0, 0.1, planned.shape), -1, 1).astype(np.float32)

        for key, value in _step_all(venv, act).items():
            data[f"{name}/{key}"] = value
    np.savez_compressed(path, versions=np.array(_versions()), **data)


def replay(recorded: str, path: str) -> None:
    src = np.load(recorded)
    data: dict[str, np.ndarray] = {}
    names = mw.task_names("MT10")
    copies = src[f"{names[0]}/actions"].shape[1]
    for venv, name in zip(_envs(copies), names):
        actions = src[f"{name}/actions"]
        for key, value in _step_all(venv, lambda t, obs, a=actions: a[t] if t < len(a) else None).items():
            data[f"{name}/{key}"] = value
    np.savez_compressed(path, versions=np.array(_versions()), **data)


def compare(a_path: str, b_path: str) -> None:
    a, b = np.load(a_path), np.load(b_path)
    print(f"A: {' '.join(a['versions'])}\nB: {' '.join(b['versions'])}\n")
    print(
        "| task | equal bit for bit | first step that differs | max obs difference | max reward difference "
        "| successful episodes A / B |"
    )
    print("|---|---|---|---|---|---|")
    for name in mw.task_names("MT10"):
        oa, ob = a[f"{name}/obs"], b[f"{name}/obs"]
        ra, rb = a[f"{name}/reward"], b[f"{name}/reward"]
        sa, sb = a[f"{name}/success"], b[f"{name}/success"]
        equal = np.array_equal(oa, ob) and np.array_equal(ra, rb) and np.array_equal(sa, sb)
        differs = np.flatnonzero((oa != ob).reshape(len(oa), -1).any(axis=1))
        first = "-" if equal else str(differs[0] if differs.size else "rewards only")
        episodes = (sa.reshape(-1, 500, sa.shape[1]).max(axis=1), sb.reshape(-1, 500, sb.shape[1]).max(axis=1))
        print(
            f"| {name} | {'yes' if equal else 'no'} | {first} | {np.abs(oa - ob).max():.3g} | {np.abs(ra - rb).max():.3g} "
            f"| {int(episodes[0].sum())} / {int(episodes[1].sum())} of {episodes[0].size} |"
        )


def _versions() -> list[str]:
    return [f"{p} {version(p)}" for p in ("metaworld", "mujoco", "gymnasium", "numpy")] + [f"python {sys.version.split()[0]}"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record")
    rec.add_argument("out")
    rec.add_argument("--copies", type=int, default=2)
    rec.add_argument("--steps", type=int, default=1000, help="a multiple of 500")
    rep = sub.add_parser("replay")
    rep.add_argument("recorded")
    rep.add_argument("out")
    cmp = sub.add_parser("compare")
    cmp.add_argument("a")
    cmp.add_argument("b")
    args = parser.parse_args()
    if args.command == "record":
        record(args.out, args.copies, args.steps)
    elif args.command == "replay":
        replay(args.recorded, args.out)
    else:
        compare(args.a, args.b)


if __name__ == "__main__":
    main()
