from sb3_erp.mt_ppo.mt_ppo import MultiTaskPPO
from sb3_erp.mt_ppo.policies import BPNNPolicy, IndependentMlpPolicy

__all__ = ["BPNNPolicy", "IndependentMlpPolicy", "MultiTaskPPO"]
