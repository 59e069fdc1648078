"""sb3-erp: multi-task PPO with Episodic Return Progress task selection and bidirectional
progressive networks (ERP-BPNN), as a Stable-Baselines3 extension."""

from sb3_erp.common.callbacks import (
    ERPCallback,
    MultiTaskCallback,
    RandomTaskCallback,
    ScriptedTaskCallback,
    StopTrainingOnEpisodes,
    TaskEvalCallback,
    TaskSelectionCallback,
)
from sb3_erp.mt_ppo import BPNNPolicy, IndependentMlpPolicy, MultiTaskPPO
from sb3_erp.version import __version__

__all__ = [
    "BPNNPolicy",
    "ERPCallback",
    "IndependentMlpPolicy",
    "MultiTaskCallback",
    "MultiTaskPPO",
    "RandomTaskCallback",
    "ScriptedTaskCallback",
    "StopTrainingOnEpisodes",
    "TaskEvalCallback",
    "TaskSelectionCallback",
    "__version__",
]
