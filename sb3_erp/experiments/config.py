"""One typed config per run (CleanRL style), read from rl-zoo3-style YAML and validated up front.

Every key of a method's entry maps to a field of :class:`TrainConfig`; unknown keys, wrong types
and impossible values raise :class:`ConfigError` naming the file, the method and the key, before
anything is built or trained.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

#: The packaged copy of the repository's ``hyperparams/`` folder.
HYPERPARAMS_DIR = Path(__file__).resolve().parent.parent / "hyperparams"
DEFAULT_CONFIG = HYPERPARAMS_DIR / "reacher.yml"

POLICIES = ("BPNNPolicy", "IndependentMlpPolicy", "SharedMlpPolicy")
TASK_SELECTIONS = ("erp", "random", "round-robin", "tscl-online", "tscl-window", "tscl-sampling", "success-progress")


class ConfigError(ValueError):
    """A configuration problem, with where it is and what was expected."""


@dataclass
class TrainConfig:
    """Everything a run depends on. Field names are the YAML keys.

    A key left out takes ``MultiTaskPPO``'s default, as rl-zoo3 leaves SB3's (SB3's PPO
    defaults, modules of [64, 64]); ``hyperparams/reacher.yml`` spells out the paper's values.
    """

    envs: list[str] = field(
        default_factory=lambda: ["sb3_erp/Reacher2DoF-v0", "sb3_erp/Reacher3DoF-v0", "sb3_erp/Reacher4DoF-v0"]
    )
    n_envs: int = 1
    normalize: bool = field(default=True, metadata={"model": True})
    policy: str = "BPNNPolicy"
    #: The policy's keyword arguments, a Python expression (rl-zoo3's); ``dict()``: its defaults.
    policy_kwargs: str | dict[str, Any] = field(default="dict()", metadata={"model": True})
    #: Episode budget across tasks (training and evaluation); ``null`` for none. At least one of
    #: ``n_episodes`` and ``n_timesteps`` is set; the run stops at the first one reached.
    n_episodes: int | None = None
    #: Step budget across tasks (rl-zoo3's key), checked at iteration ends; ``null`` for none.
    n_timesteps: int | None = None
    n_steps: int = field(default=2048, metadata={"model": True})
    batch_size: int = field(default=64, metadata={"model": True})
    n_epochs: int = field(default=10, metadata={"model": True})
    gamma: float = field(default=0.99, metadata={"model": True})
    gae_lambda: float = field(default=0.95, metadata={"model": True})
    learning_rate: float | str = field(default=3e-4, metadata={"model": True})
    clip_range: float | str = field(default=0.2, metadata={"model": True})
    ent_coef: float = field(default=0.0, metadata={"model": True})
    vf_coef: float = field(default=0.5, metadata={"model": True})
    max_grad_norm: float = field(default=0.5, metadata={"model": True})
    normalize_advantage: bool = field(default=True, metadata={"model": True})
    #: SB3's value clipping (``null``: none); the options below are ``MultiTaskPPO``'s
    #: (docs/METAWORLD.md, "PPO options"): ``sb3`` | ``max``, ``minibatch`` | ``task``,
    #: recompute GAE every epoch, ``mixed`` | ``stratified``.
    clip_range_vf: float | None = field(default=None, metadata={"model": True})
    value_clip_loss: str = field(default="sb3", metadata={"model": True})
    advantage_normalization: str = field(default="minibatch", metadata={"model": True})
    recompute_advantages: bool = field(default=False, metadata={"model": True})
    minibatch_sampling: str = field(default="mixed", metadata={"model": True})
    jumpstart_iterations: int = field(default=20, metadata={"model": True})
    task_selection: str = "erp"
    window: int = 5
    selection: str = "argmax"
    temperature: float = 1.0
    epsilon: float = 0.1
    erp_returns: str = "normalized"
    erp_absolute: bool = False
    eval_updates_normalization: bool = field(default=True, metadata={"model": True})
    #: Rollouts of n_steps per evaluated task and main-loop iteration (1: the paper).
    eval_rollouts: int = field(default=1, metadata={"model": True})
    #: Evaluate the other tasks every ``eval_every`` main-loop iterations (1: the paper).
    eval_every: int = field(default=1, metadata={"model": True})
    #: Evaluate the other tasks side by side, one forward per step (``MultiTaskPPO``'s
    #: ``batched_evaluation``: faster with many tasks or wide modules, equal to float32 rounding).
    batched_evaluation: bool = field(default=False, metadata={"model": True})
    #: Step of TSCL's Online teacher (task_selection: tscl-online).
    teacher_alpha: float = 0.1
    #: task_selection: success-progress (``SuccessProgressCallback``, over the last ``window``
    #: success records): its signal (``progress`` | ``difficulty``), the unsolved tasks' uniform
    #: share, the mean success of a solved task, and a solved task's rate against uniform choice;
    #: how signals become probabilities (``proportional`` | ``rank``: PLR's, with its temperature),
    #: and PLR's staleness share.
    success_rule: str = "progress"
    floor: float = 0.2
    solved_threshold: float = 0.9
    solved_rate: float = 0.25
    prioritization: str = "proportional"
    rank_temperature: float = 0.1
    staleness: float = 0.0
    fused: bool = field(default=True, metadata={"model": True})
    #: torch's and numpy's BLAS threads for the run (1: one run a core, the default). More help
    #: only where the update's matrix products are large (3 x 400 networks: docs/PERFORMANCE.md);
    #: float sums then split over threads, so a run's bits depend on this number.
    threads: int = 1
    seed: int = field(default=0, metadata={"model": True})
    checkpoint_every: int = 1
    callback: str | list[Any] | dict[str, Any] | None = None
    #: Reacher goal: ``null`` (a new one every episode, Reacher-v5), ``[x, y]`` (fixed), or
    #: ``seed`` (the "single goal" protocol: one goal drawn from Reacher-v5's distribution with
    #: the run's seed, the same for every arm, kept for the whole run).
    goal: str | list[float] | None = None
    #: Meta-World tasks on sb3-erp's ``MetaWorldVecEnv`` (metaworld's own results, bit for bit,
    #: at two to five times the speed; its state saved in checkpoints) or, with ``false``, on
    #: metaworld's own envs (docs/METAWORLD.md).
    metaworld_fast: bool = True
    #: Tasks added to the run after it started, in order (``sb3-erp train --resume DIR --add-task
    #: ID`` appends one; ``MultiTaskPPO.add_task``): each gets its module, a jumpstart of
    #: ``jumpstart_iterations`` alone, then the main loop goes on over every task.
    added_envs: list[str] = field(default_factory=list)
    #: After an added task's jumpstart, train it alone from then on (the progressive-network
    #: protocol) instead of returning to the main loop.
    added_alone: bool = False
    #: Laterals from an added module into the existing ones too (zero at the addition, trained
    #: with the existing tasks): backward transfer. Default off: the existing tasks stay as they were.
    backward_transfer: bool = False
    #: SB3's ``tensorboard_log``: a folder for TensorBoard event files (``null``: none). Each run
    #: writes to ``<tensorboard_log>/<method>_<seed folder>_<N>``, as SB3 names its runs.
    tensorboard_log: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


_FIELDS = {f.name: f for f in dataclasses.fields(TrainConfig)}
#: The keys passed to ``MultiTaskPPO`` under their own name (``tests/test_defaults.py`` checks
#: them, and their defaults, against its signature).
MODEL_KEYS = tuple(name for name, f in _FIELDS.items() if f.metadata.get("model"))


def _accepted(hint: Any) -> tuple[type, ...]:
    """The YAML value types a field's annotation accepts (an int where a float is expected too)."""
    if hint is Any:
        return (object,)
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        return tuple(t for arg in typing.get_args(hint) for t in _accepted(arg))
    origin = typing.get_origin(hint) or hint
    if origin is type(None):
        return (type(None),)
    return (float, int) if origin is float else (origin,)


#: Each key's accepted types, from :class:`TrainConfig`'s annotations.
_TYPES: dict[str, tuple[type, ...]] = {name: _accepted(hint) for name, hint in typing.get_type_hints(TrainConfig).items()}


def _type_name(types: tuple[type, ...]) -> str:
    return " or ".join("null" if t is type(None) else t.__name__ for t in types)


def _schedule_ok(value: Any) -> bool:
    if isinstance(value, str):
        kind, _, number = value.partition("_")
        try:
            return kind == "lin" and float(number) > 0
        except ValueError:
            return False
    return value > 0


def validate(raw: Any, where: str = "config") -> TrainConfig:
    """Check a method's entry and build its :class:`TrainConfig`; raise :class:`ConfigError` otherwise.

    :param raw: the mapping read from YAML (keys as :class:`TrainConfig`'s fields).
    :param where: how to name the entry in errors, e.g. ``"hyperparams/reacher.yml [erp-bpnn]"``.
    """
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: expected a mapping of hyperparameters, got {type(raw).__name__}")
    for key, value in raw.items():
        if not isinstance(key, str) or key not in _FIELDS:
            hint = difflib.get_close_matches(str(key), list(_FIELDS), n=1)
            raise ConfigError(f"{where}: unknown key {key!r}" + (f" (did you mean {hint[0]!r}?)" if hint else ""))
        types = _TYPES[key]
        # bool is an int in Python: a boolean where a number is expected is a typo, not a 1.
        if not isinstance(value, types) or (isinstance(value, bool) and bool not in types):
            raise ConfigError(f"{where}: {key} must be {_type_name(types)}, got {value!r} ({type(value).__name__})")
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{where}: {key} must be finite, got {value!r}")
    config = TrainConfig(**raw)

    def require(ok: bool, key: str, expected: str) -> None:
        if not ok:
            raise ConfigError(f"{where}: {key} {expected}, got {getattr(config, key)!r}")

    require(
        len(config.envs) >= 1 and all(isinstance(e, str) and e for e in config.envs),
        "envs",
        "must be a non-empty list of env ids",
    )
    require(len(set(config.envs)) == len(config.envs), "envs", "must not repeat an env id")
    import gymnasium as gym

    import sb3_erp.envs  # noqa: F401  (registers the reachers)
    from sb3_erp.envs import metaworld

    _expand_metaworld(config, where)
    require(
        all(isinstance(e, str) and e for e in config.added_envs) and not set(config.added_envs) & set(config.envs),
        "added_envs",
        "must be env ids not among envs",
    )
    require(len(set(config.added_envs)) == len(config.added_envs), "added_envs", "must not repeat an env id")
    for env_id in [*config.envs, *config.added_envs]:
        if env_id not in gym.registry and not metaworld.is_metaworld_id(env_id):
            hint = difflib.get_close_matches(env_id, list(gym.registry), n=1)
            raise ConfigError(f"{where}: envs: unknown env id {env_id!r}" + (f" (did you mean {hint[0]!r}?)" if hint else ""))
    for key in ("n_envs", "n_steps", "n_epochs", "checkpoint_every"):
        require(getattr(config, key) >= 1, key, "must be >= 1")
    for key in ("n_episodes", "n_timesteps"):
        require(getattr(config, key) is None or getattr(config, key) >= 1, key, "must be >= 1 or null")
    require(config.n_episodes is not None or config.n_timesteps is not None, "n_episodes", "or n_timesteps must be set")
    require(config.batch_size >= 2, "batch_size", "must be >= 2")
    require(0 < config.gamma <= 1, "gamma", "must be in (0, 1]")
    require(0 <= config.gae_lambda <= 1, "gae_lambda", "must be in [0, 1]")
    require(_schedule_ok(config.learning_rate), "learning_rate", "must be > 0 or 'lin_<value>'")
    require(_schedule_ok(config.clip_range), "clip_range", "must be > 0 or 'lin_<value>'")
    require(config.clip_range_vf is None or config.clip_range_vf > 0, "clip_range_vf", "must be > 0 or null")
    require(config.threads >= 1, "threads", "must be at least 1")
    for key in ("ent_coef", "vf_coef"):
        require(getattr(config, key) >= 0, key, "must be >= 0")
    require(config.max_grad_norm > 0, "max_grad_norm", "must be > 0")
    require(config.policy in POLICIES, "policy", f"must be one of {POLICIES}")
    require(config.task_selection in TASK_SELECTIONS, "task_selection", f"must be one of {TASK_SELECTIONS}")
    require(config.seed >= 0, "seed", "must be >= 0")
    _check_with_the_library(config, where)
    policy_kwargs(config, where)
    _check_goal(config, where)
    return config


#: The config's key for a library argument whose name differs.
_CONFIG_KEY = {"returns": "erp_returns", "alpha": "teacher_alpha"}


def _check_with_the_library(config: TrainConfig, where: str) -> None:
    """The checks ``MultiTaskPPO`` and the task selectors make when they are built, made here
    before anything is (the same functions, so each is written once), as :class:`ConfigError`."""
    from sb3_erp.mt_ppo import checks as model_checks
    from sb3_erp.mt_ppo import ppo_update, success_selection, task_selection

    checks = [
        lambda: ppo_update.UpdateOptions(
            config.value_clip_loss, config.advantage_normalization, config.recompute_advantages, config.minibatch_sampling
        ),
        lambda: model_checks.resolve_jumpstart(config.jumpstart_iterations, config.policy == "SharedMlpPolicy"),
        lambda: model_checks.check_evaluation(config.eval_rollouts, config.eval_every),
        lambda: model_checks.check_batch_size(
            config.batch_size,
            config.n_steps,
            [config.n_envs] * len(config.envs),
            config.policy == "SharedMlpPolicy",
            config.envs,
        ),
        lambda: task_selection.check_progress_signal(config.window, config.erp_returns),
        lambda: task_selection.check_selection(config.selection, config.temperature, config.epsilon),
        lambda: task_selection.check_teacher_alpha(config.teacher_alpha),
        lambda: success_selection.check_success_selection(
            config.window,
            config.success_rule,
            config.floor,
            config.solved_threshold,
            config.solved_rate,
            config.prioritization,
            config.rank_temperature,
            config.staleness,
        ),
    ]
    for check in checks:
        try:
            check()
        except ValueError as exc:
            name, _, rest = str(exc).partition(" ")
            raise ConfigError(f"{where}: {_CONFIG_KEY.get(name, name)} {rest}") from None


def _expand_metaworld(config: TrainConfig, where: str) -> None:
    """``Meta-World/<task>`` ids checked against metaworld, ``Meta-World/MT10`` (MT25, MT50)
    replaced by its tasks' ids; a clear error without metaworld."""
    from sb3_erp.envs import metaworld

    if not any(metaworld.is_metaworld_id(e) for e in config.envs):
        return
    expanded: list[str] = []
    for env_id in config.envs:
        if not metaworld.is_metaworld_id(env_id):
            expanded.append(env_id)
            continue
        try:
            expanded.extend(metaworld.PREFIX + name for name in metaworld.task_names([env_id]))
        except (ImportError, ValueError) as exc:
            raise ConfigError(f"{where}: envs: {exc}") from None
    if len(set(expanded)) != len(expanded):
        raise ConfigError(f"{where}: envs must not repeat a task, got {expanded}")
    config.envs = expanded


def _check_goal(config: TrainConfig, where: str) -> None:
    """``goal`` is null, ``seed`` or a reachable ``[x, y]``, and only for the reachers."""
    if config.goal is None:
        return
    from sb3_erp.envs import REACHER_DOFS, reacher_id
    from sb3_erp.envs.reacher import check_goal

    if not all(e in {reacher_id(d) for d in REACHER_DOFS} for e in config.envs):
        raise ConfigError(f"{where}: goal applies to the sb3_erp reachers only, got {config.goal!r}")
    if config.goal != "seed":
        try:
            check_goal(config.goal)
        except ValueError as exc:
            raise ConfigError(f"{where}: goal must be null, 'seed' or [x, y]: {exc}") from None


def resolve_goal(config: TrainConfig) -> tuple[float, float] | None:
    """The reacher goal a run uses: ``None`` (random goals), the config's ``[x, y]``, or for
    ``goal: seed`` the one drawn with the run's seed (:func:`sb3_erp.envs.reacher.single_goal`)."""
    if config.goal is None:
        return None
    if config.goal == "seed":
        from sb3_erp.envs.reacher import single_goal

        return single_goal(config.seed)
    x, y = config.goal
    return float(x), float(y)


def policy_kwargs(config: TrainConfig, where: str = "config") -> dict[str, Any]:
    """``policy_kwargs`` as a dict, evaluated the rl-zoo3 way (config files are trusted code)."""
    if isinstance(config.policy_kwargs, dict):
        return dict(config.policy_kwargs)
    from torch import nn

    try:
        value = eval(config.policy_kwargs, {"nn": nn, "dict": dict, "__builtins__": {}})
    except Exception as exc:
        raise ConfigError(f"{where}: policy_kwargs {config.policy_kwargs!r} is not a valid expression: {exc}") from None
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: policy_kwargs must evaluate to a dict, got {type(value).__name__}")
    accepted = policy_keywords(config.policy)
    for key in value:
        if key not in accepted:
            hint = difflib.get_close_matches(str(key), sorted(accepted), n=1)
            raise ConfigError(
                f"{where}: policy_kwargs: {config.policy} has no argument {key!r}"
                + (f" (did you mean {hint[0]!r}?)" if hint else "")
            )
    return value


def policy_keywords(policy: str) -> set[str]:
    """The keyword arguments a config's ``policy_kwargs`` may give ``policy`` (its constructor's,
    through every ``**kwargs`` it passes on, less what ``MultiTaskPPO`` fills in)."""
    import inspect

    from sb3_erp import mt_ppo

    names: set[str] = set()
    for cls in getattr(mt_ppo, policy).__mro__:
        if "__init__" not in vars(cls):
            continue
        parameters = inspect.signature(cls.__init__).parameters.values()
        names |= {p.name for p in parameters if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
        if not any(p.kind is p.VAR_KEYWORD for p in parameters):
            break
    return names - {"self", "observation_space", "action_space", "lr_schedule", "action_spaces", "task"}


def read_run_config(path: str | Path) -> TrainConfig:
    """The validated config a run saved (its ``config.yml``).

    :param path: the run's ``config.yml``.
    """
    return validate(read_yaml(path), where=str(path))


#: Config keys whose value makes a run depend on its budget (a ``lin_`` schedule runs over it).
BUDGET_DEPENDENT = ("learning_rate", "clip_range")


def budget_dependent_keys(config: TrainConfig) -> list[str]:
    """The keys of ``config`` that make its rows depend on ``n_episodes`` (schedule strings)."""
    return [key for key in BUDGET_DEPENDENT if isinstance(getattr(config, key), str)]


def methods(path: str | Path = DEFAULT_CONFIG) -> list[str]:
    """The method names (top-level keys) of a hyperparameter file."""
    return list(_read(Path(path)))


def read_yaml(path: str | Path) -> Any:
    """The content of a YAML file; :class:`ConfigError` naming the file and line if it is not valid.

    :param path: the file.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot be read ({exc})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{path}, line {mark.line + 1}, column {mark.column + 1}" if mark is not None else str(path)
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(f"{where}: not valid YAML: {problem}") from None


def _read(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ConfigError(f"{path}: no such config file")
    content = read_yaml(path)
    if not isinstance(content, dict) or not content:
        raise ConfigError(f"{path}: expected a mapping from method names to hyperparameters")
    return content


def load_config(path: str | Path, method: str, overrides: dict[str, Any] | None = None) -> TrainConfig:
    """Read ``method``'s entry of a hyperparameter file, apply ``overrides`` and validate.

    :param path: YAML file in rl-zoo3's format.
    :param method: top-level key (e.g. ``erp-bpnn``).
    :param overrides: values that replace the file's (e.g. from the command line).
    """
    path = Path(path)
    content = _read(path)
    if method not in content:
        hint = difflib.get_close_matches(method, [str(k) for k in content], n=1)
        raise ConfigError(
            f"{path}: unknown method {method!r}; the file defines {sorted(map(str, content))}"
            + (f" (did you mean {hint[0]!r}?)" if hint else "")
        )
    raw = content[method]
    if isinstance(raw, dict):
        raw = {**raw, **(overrides or {})}
    return validate(raw, where=f"{path} [{method}]")
