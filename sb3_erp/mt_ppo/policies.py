from sb3_erp.common.policies import BPNNPolicy, IndependentMlpPolicy
from sb3_erp.common.shared_policy import SharedMlpPolicy

__all__ = ["BPNNPolicy", "IndependentMlpPolicy", "SharedMlpPolicy"]
