from typing import Any

from sb3_erp.common.policies import BPNNPolicy, IndependentMlpPolicy, SharedMlpPolicy
from sb3_erp.mt_ppo.base import MultiTaskPPOBase
from sb3_erp.mt_ppo.mt_ppo import MultiTaskPPO
from sb3_erp.mt_ppo.mtppo import MTPPO
from sb3_erp.mt_ppo.paper import PAPER_HYPERPARAMS


def algorithm_for(policy: Any) -> type[MultiTaskPPOBase]:
    """The algorithm that trains ``policy`` (an alias or a class): :class:`MTPPO` for a shared
    network with a task id input (``SharedMlpPolicy``), :class:`MultiTaskPPO` otherwise.

    :param policy: a policy alias or class.
    """
    if isinstance(policy, str):
        return MTPPO if policy in MTPPO.policy_aliases else MultiTaskPPO
    return MTPPO if getattr(policy, "task_id_inputs", False) else MultiTaskPPO


__all__ = [
    "MTPPO",
    "PAPER_HYPERPARAMS",
    "BPNNPolicy",
    "IndependentMlpPolicy",
    "MultiTaskPPO",
    "MultiTaskPPOBase",
    "SharedMlpPolicy",
    "algorithm_for",
]
