"""The reachers' observation layout, apart from their MuJoCo model (no MuJoCo import)."""

from __future__ import annotations


def reacher_observation_layout(n_links: int) -> dict[str, int]:
    """Named segments of the observation of an ``n_links`` reacher, in order, with their widths."""
    return {"cos": n_links, "sin": n_links, "target": 2, "qvel": n_links, "fingertip_to_target": 2}
