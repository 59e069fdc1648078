"""Errors of the harness that several commands raise."""


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message says how to install it."""


#: The import names of the harness's dependencies (pyproject.toml's ``harness`` extra).
HARNESS_MODULES = frozenset(
    {"requests", "matplotlib", "tqdm", "rich", "tensorboard", "threadpoolctl", "optuna", "moviepy", "imageio"}
    | {"rliable", "pandas", "statsmodels", "scipy", "arch", "seaborn"}
)


def missing_harness_module(exc: ModuleNotFoundError, command: str) -> str | None:
    """The message for a command that could not import one of the harness's dependencies
    (``None`` when the missing module is not one of them).

    :param exc: the import's error.
    :param command: the ``sb3-erp`` command that needed it.
    """
    name = (exc.name or "").split(".")[0]
    if name not in HARNESS_MODULES:
        return None
    return f'sb3-erp {command} needs {name}, one of the command line\'s dependencies: pip install "sb3-erp[harness]"'
