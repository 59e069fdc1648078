"""The networks and the policies: the BPNN module set (``bpnn``: Eq. 1, full, subset and low-rank
laterals), a BPNN grown task by task (``progressive``), the per-task policies (``bpnn_policy``:
:class:`BPNNPolicy`, :class:`IndependentMlpPolicy`), MTPPO's shared network (``shared_policy``:
:class:`SharedMlpPolicy`) and its per-task value normalisation (``popart``)."""

from sb3_erp.common.policies.bpnn_policy import BPNNPolicy, IndependentMlpPolicy
from sb3_erp.common.policies.shared_policy import SharedMlpPolicy

__all__ = ["BPNNPolicy", "IndependentMlpPolicy", "SharedMlpPolicy"]
