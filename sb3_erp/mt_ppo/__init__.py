from sb3_erp.mt_ppo.mt_ppo import MultiTaskPPO
from sb3_erp.mt_ppo.paper import PAPER_HYPERPARAMS
from sb3_erp.mt_ppo.policies import BPNNPolicy, IndependentMlpPolicy, SharedMlpPolicy

__all__ = ["PAPER_HYPERPARAMS", "BPNNPolicy", "IndependentMlpPolicy", "MultiTaskPPO", "SharedMlpPolicy"]
