"""Adding a task to a trained model (lifelong learning): :meth:`TaskGrowth.add_task`.

The new task gets a module of its own in the actor and the critic (a progressive network's new
column, :mod:`sb3_erp.common.progressive`), with laterals from every existing module that train
with it; the existing modules, their Adam state and their tasks' envs, normalisation and history
stay as they were, so every existing task acts and values exactly as before. ``learn()`` then
continues the model's schedule: a jumpstart of the new task alone, then the main loop over all
tasks with the model's task selection, or (``alone=True``) the new task alone for good, the
progressive-network protocol.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnv, VecNormalize, unwrap_vec_normalize

from sb3_erp.common.observations import VecFlattenObservation, VecPadObservation, input_layout
from sb3_erp.common.vec_env import FastRunningMeanStd, VecCheckFinite, VecEpisodeReturn
from sb3_erp.envs import TASK_SEED_STRIDE
from sb3_erp.mt_ppo.record import ALONE, JUMPSTART, MAIN
from sb3_erp.mt_ppo.task_envs import as_vec_env, below_model_wrappers, check_task_spaces, task_name, wrap_task_env
from sb3_erp.mt_ppo.task_state import TaskSlot


class TaskGrowth:
    """The part of :class:`~sb3_erp.MultiTaskPPO` that adds tasks to a model."""

    #: Each added task: ``{"task": index, "start": iteration its jumpstart starts, "jumpstart":
    #: iterations, "alone": bool}``, in order.
    task_additions: list[dict[str, Any]]

    @property
    def initial_n_tasks(self) -> int:
        """The number of tasks the model was built with."""
        return self.n_tasks - len(getattr(self, "task_additions", []))  # type: ignore[attr-defined]

    def add_task(
        self,
        env: VecEnv | str,
        name: str | None = None,
        jumpstart_iterations: int | None = None,
        alone: bool = False,
        backward_transfer: bool = False,
    ) -> int:
        """Add a task to this model: a new actor and critic module and head for ``env``'s own
        observation and action spaces, its own normalisation, the optimizer grown to match.

        Laterals from every existing module into the new one train with it; nothing flows from
        the new module into the existing ones unless ``backward_transfer`` (then those laterals
        start at exactly zero and train when an existing task trains again). Every existing
        task's ``predict`` and values are unchanged by the addition, bit for bit, and so are its
        module's tensors and Adam moments while the new task trains.

        The next ``learn()`` runs ``jumpstart_iterations`` iterations of the new task alone
        (default: the model's ``jumpstart_iterations``), then the main loop over all tasks with
        the task selection passed to it, or with ``alone`` the new task alone from then on
        (phase ``"alone"``, the progressive-network protocol; the other tasks are not evaluated).

        :param env: the new task's env (a VecEnv, or a gymnasium id made into as many copies as
            the first task has), without ``VecNormalize`` (the model adds one if it normalises).
        :param name: its name (default: from the env's id); must differ from every task's.
        :param jumpstart_iterations: iterations of the new task alone first.
        :param alone: train only the new task after its jumpstart.
        :param backward_transfer: laterals from the new module into the existing ones (set at a
            model's first addition, kept for the next ones).
        :return: the new task's index.
        """
        from sb3_erp.common.policies import BPNNPolicy

        policy = self.policy  # type: ignore[attr-defined]
        if getattr(self, "shared", False) or not isinstance(policy, BPNNPolicy):
            raise TypeError(
                "add_task needs a policy of per-task modules (BPNNPolicy or IndependentMlpPolicy), "
                f"not {type(policy).__name__}: an MTPPO network's input and output are fixed by its task set"
            )
        if not self._task_envs:  # type: ignore[attr-defined]
            raise RuntimeError(
                "this model was loaded without envs: load it with its tasks' envs to add one "
                "(MultiTaskPPO.load(path, envs=[...]))"
            )
        if self._bound_task is not None:  # type: ignore[attr-defined]
            raise RuntimeError("add_task cannot run inside a task context")
        if self.iteration < self._jumpstart_end():
            raise RuntimeError(
                f"the model is inside a jumpstart (iteration {self.iteration} of {self._jumpstart_end()}): "  # type: ignore[attr-defined]
                "train it past the jumpstart before adding a task"
            )
        k = self.n_tasks  # type: ignore[attr-defined]
        first = self._task_envs[0]  # type: ignore[attr-defined]
        seed = None if self.seed is None else self.seed + k * TASK_SEED_STRIDE  # type: ignore[attr-defined]
        user_env = as_vec_env(env, first.num_envs, seed)
        name = task_name(user_env, k) if name is None else str(name)
        if name in self.task_names:  # type: ignore[attr-defined]
            raise ValueError(
                f"a task named {name!r} is already in the model ({self.task_names}): give add_task another name"  # type: ignore[attr-defined]
            )
        check_task_spaces([user_env], [name])
        jumpstart = self.jumpstart_iterations if jumpstart_iterations is None else int(jumpstart_iterations)  # type: ignore[attr-defined]
        if jumpstart < 0:
            raise ValueError(f"jumpstart_iterations must be >= 0, got {jumpstart}")

        names = [*self.task_names, name]  # type: ignore[attr-defined]
        observation_spaces = [*self.task_observation_spaces, user_env.observation_space]  # type: ignore[attr-defined]
        layout = input_layout(names, observation_spaces)
        size = None if layout is None else max(stop for _, stop in layout.values())
        current = self.policy.features_dim  # type: ignore[attr-defined]
        if size is not None and size > current:
            # Larger observations: the input grows at its end, every existing task is padded
            # onto it (its modules keep reading their own first entries).
            self._grow_input(size)
        elif size is not None and self.observation_layout is None:  # type: ignore[attr-defined]
            # The existing tasks filled the input; the new one is padded onto it.
            size = current
        wrapped = wrap_task_env(
            user_env,
            name,
            size,
            self.normalize,  # type: ignore[attr-defined]
            self.normalize_kwargs,  # type: ignore[attr-defined]
            self.gamma,  # type: ignore[attr-defined]
            None,
        )
        if wrapped.observation_space.shape != self.observation_space.shape:  # type: ignore[attr-defined]
            raise ValueError(
                f"task {name!r}: its input {wrapped.observation_space.shape} is not the model's {self.observation_space.shape}"  # type: ignore[attr-defined]
            )
        self.batched_evaluation = False  # type: ignore[attr-defined]

        self.policy = policy.with_task(  # type: ignore[attr-defined]
            wrapped.action_space, input_size=wrapped.observation_space.shape[0], backward=backward_transfer
        )
        self.policy_kwargs = {**self.policy_kwargs, "growth": self.policy.growth}  # type: ignore[attr-defined]
        self.task_names = names  # type: ignore[attr-defined]
        self.task_observation_spaces = observation_spaces  # type: ignore[attr-defined]
        self.observation_layout = layout if layout is None else {n: layout[n] for n in names}  # type: ignore[attr-defined]
        self._raw_envs.append(below_model_wrappers(user_env))  # type: ignore[attr-defined]
        self._task_envs.append(wrapped)  # type: ignore[attr-defined]
        self.task_action_spaces = [*self.task_action_spaces, wrapped.action_space]  # type: ignore[attr-defined]
        self._slots.append(TaskSlot(env=wrapped, rollout_buffer=self._buffer_for(wrapped)))  # type: ignore[attr-defined]
        self.history = [record.with_tasks(k + 1) for record in self.history]  # type: ignore[attr-defined]
        self.task_additions = [
            *getattr(self, "task_additions", []),
            {"task": k, "start": self.iteration, "jumpstart": jumpstart, "alone": bool(alone)},  # type: ignore[attr-defined]
        ]
        self._fused_checked = False
        return k

    def _grow_input(self, size: int) -> None:
        """Pad every existing task onto an input of ``size`` values: its env wrapped anew above
        the user's env, its normalisation statistics grown (the new entries are always zero, so
        they normalise to zero), its last observations padded, its buffer made for the new size."""
        for k, (env, slot) in enumerate(zip(self._task_envs, self._slots)):  # type: ignore[attr-defined]
            below, model_normalizer = _user_env(env)
            grown = wrap_task_env(
                below,
                self.task_names[k],  # type: ignore[attr-defined]
                size,
                self.normalize,  # type: ignore[attr-defined]
                self.normalize_kwargs,  # type: ignore[attr-defined]
                self.gamma,  # type: ignore[attr-defined]
                None,
            )
            if model_normalizer is not None:
                normalizer = unwrap_vec_normalize(grown)
                assert normalizer is not None and normalizer is not model_normalizer
                normalizer.obs_rms = _grown_statistics(model_normalizer.obs_rms, size)
                normalizer.ret_rms = copy.deepcopy(model_normalizer.ret_rms)
                normalizer.returns = model_normalizer.returns.copy()
                normalizer.training = model_normalizer.training
            if isinstance(env, VecEpisodeReturn) and isinstance(grown, VecEpisodeReturn):
                grown._sums[:] = env._sums
            if slot.last_obs is not None:
                padded = np.zeros((slot.last_obs.shape[0], size), dtype=slot.last_obs.dtype)
                padded[:, : slot.last_obs.shape[1]] = slot.last_obs
                slot.last_obs = padded
            self._task_envs[k] = slot.env = grown  # type: ignore[attr-defined]
        self.observation_space = self._task_envs[0].observation_space  # type: ignore[attr-defined]
        self.task_observation_space = self.observation_space  # type: ignore[attr-defined]
        for slot in self._slots:  # type: ignore[attr-defined]
            slot.rollout_buffer = self._buffer_for(slot.env)
        self.rollout_buffer = self._slots[0].rollout_buffer  # type: ignore[attr-defined]

    def _buffer_for(self, env: VecEnv) -> Any:
        """A rollout buffer for one task's ``env`` on the model's input, as ``_setup_model`` makes them."""
        return self.rollout_buffer_class(  # type: ignore[attr-defined]
            self.n_steps,  # type: ignore[attr-defined]
            self.observation_space,  # type: ignore[attr-defined]
            env.action_space,
            device=self.device,  # type: ignore[attr-defined]
            gamma=self.gamma,  # type: ignore[attr-defined]
            gae_lambda=self.gae_lambda,  # type: ignore[attr-defined]
            n_envs=env.num_envs,
            **self.rollout_buffer_kwargs,  # type: ignore[attr-defined]
        )

    # --- the schedule with added tasks --------------------------------------------------------

    def _jumpstart_end(self) -> int:
        """The iteration at which the last jumpstart (the model's or an added task's) ends."""
        additions = getattr(self, "task_additions", [])
        if additions:
            last = additions[-1]
            return int(last["start"] + last["jumpstart"])
        return self.jumpstart_iterations * self.n_tasks  # type: ignore[attr-defined]

    def _grown_phase_and_task(self) -> tuple[str, int] | None:
        """Phase and task of the next iteration when tasks were added and it is not the main
        loop's (an added task's jumpstart, or its iterations alone); ``None`` otherwise."""
        for addition in reversed(getattr(self, "task_additions", [])):
            start, length = addition["start"], addition["jumpstart"]
            if self.iteration < start:  # type: ignore[attr-defined]
                continue
            if self.iteration < start + length:  # type: ignore[attr-defined]
                return JUMPSTART, int(addition["task"])
            if addition["alone"]:
                return ALONE, int(addition["task"])
            return None
        return None

    def _main_iteration(self) -> int:
        """How many main-loop iterations came before this one (``eval_every``'s count)."""
        if not getattr(self, "task_additions", []):
            return self.iteration - self.jumpstart_iterations * self.n_tasks  # type: ignore[attr-defined]
        return sum(record["phase"] == MAIN for record in self.history)  # type: ignore[attr-defined]


def _user_env(env: VecEnv) -> tuple[VecEnv, VecNormalize | None]:
    """A task's env as the user gave it (below the model's padding and finite check), and the
    normaliser the model added above it (``None`` if it added none)."""
    model_normalizer = None
    while not isinstance(env, VecCheckFinite):
        if isinstance(env, VecNormalize):
            model_normalizer = env
        env = env.venv  # type: ignore[attr-defined]
    env = env.venv
    while isinstance(env, (VecPadObservation, VecFlattenObservation)):
        env = env.venv
    return env, model_normalizer


def _grown_statistics(rms: RunningMeanStd, size: int) -> RunningMeanStd:
    """``rms`` for ``size`` entries: its own first, then mean 0 and variance 1 (entries that stay
    zero; a zero normalises to zero whatever their variance becomes)."""
    grown = RunningMeanStd(shape=(size,))
    own = rms.mean.shape[0]
    grown.mean[:own], grown.var[:own], grown.count = rms.mean, rms.var, rms.count
    return FastRunningMeanStd.like(grown)
