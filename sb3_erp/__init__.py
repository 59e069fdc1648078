"""sb3-erp: multi-task PPO with Episodic Return Progress task selection and bidirectional
progressive networks (ERP-BPNN), as a Stable-Baselines3 extension."""

from sb3_erp.common.multitask.callbacks import MultiTaskCallback, StopTrainingOnEpisodes, TaskEvalCallback
from sb3_erp.mt_ppo import MTPPO, PAPER_HYPERPARAMS, BPNNPolicy, IndependentMlpPolicy, MultiTaskPPO, SharedMlpPolicy
from sb3_erp.mt_ppo.success_selection import SuccessProgressCallback
from sb3_erp.mt_ppo.task_selection import (
    ERPCallback,
    RandomTaskCallback,
    RoundRobinTaskCallback,
    ScriptedTaskCallback,
    TaskSelectionCallback,
    TSCLOnlineCallback,
    TSCLSamplingCallback,
    TSCLWindowCallback,
)
from sb3_erp.version import __version__

__all__ = [
    "MTPPO",
    "PAPER_HYPERPARAMS",
    "BPNNPolicy",
    "ERPCallback",
    "IndependentMlpPolicy",
    "MultiTaskCallback",
    "MultiTaskPPO",
    "RandomTaskCallback",
    "RoundRobinTaskCallback",
    "ScriptedTaskCallback",
    "SharedMlpPolicy",
    "StopTrainingOnEpisodes",
    "SuccessProgressCallback",
    "TSCLOnlineCallback",
    "TSCLSamplingCallback",
    "TSCLWindowCallback",
    "TaskEvalCallback",
    "TaskSelectionCallback",
    "__version__",
]
