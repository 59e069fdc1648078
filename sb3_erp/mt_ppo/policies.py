from sb3_erp.common.policies import BPNNPolicy, IndependentMlpPolicy

__all__ = ["BPNNPolicy", "IndependentMlpPolicy"]
