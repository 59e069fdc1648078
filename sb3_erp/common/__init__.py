"""What any multi-task algorithm here shares, never importing one: ``policies`` (the networks and
the policies), ``multitask`` (callbacks, the iteration record, buffers, VecEnv wrappers,
observation layouts, normalisation) and ``checkpoint`` (the run-checkpoint file format)."""

import importlib
import sys

#: Where the modules of earlier versions' ``sb3_erp.common`` now are. Model files and checkpoints
#: pickle classes by module path (a policy class, the rollout buffer class, the history's records,
#: normalisation statistics), so these old paths stay importable for loading what was saved.
_MOVED = {
    "bpnn": "policies.bpnn",
    "progressive": "policies.progressive",
    "popart": "policies.popart",
    "shared_policy": "policies.shared_policy",
    "callbacks": "multitask.callbacks",
    "record": "multitask.record",
    "buffers": "multitask.buffers",
    "vec_env": "multitask.vec_env",
    "observations": "multitask.observations",
    "normalization": "multitask.normalization",
}
for _old, _new in _MOVED.items():
    sys.modules.setdefault(f"{__name__}.{_old}", importlib.import_module(f"{__name__}.{_new}"))
