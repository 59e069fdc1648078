from sb3_erp.common.policies import BPNNPolicy, IndependentMlpPolicy, SharedMlpPolicy

__all__ = ["BPNNPolicy", "IndependentMlpPolicy", "SharedMlpPolicy"]
