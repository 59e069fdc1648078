"""The iteration record: typed fields, read as the mapping metrics.csv and callbacks index."""

import pickle

import pytest

from sb3_erp.common.multitask.record import IterationRecord


def _record():
    stats = [{"return": -5.0, "distance": 0.1}, None, {"return": -7.0, "distance": 0.2}]
    return IterationRecord.from_stats(4, 48, 2400, "main", 0, stats, ("return", "distance"))


def test_reads_as_a_mapping_and_round_trips():
    record = _record()
    assert record["task"] == 0 and record["return"] == [-5.0, None, -7.0] and record["erp"] == [None] * 3
    assert list(record) == ["iteration", "episodes", "timesteps", "phase", "task", "return", "distance", "erp"]
    assert record.get("success_rate") is None and "distance" in record
    as_dict = dict(record)
    assert IterationRecord.from_mapping(as_dict) == record  # a history saved as dicts loads typed
    assert pickle.loads(pickle.dumps(record)) == record


def test_only_the_erp_is_set_and_it_must_fit():
    record = _record()
    record.set_erp([0.5, None, -0.1])
    assert record["erp"] == [0.5, None, -0.1]
    with pytest.raises(ValueError, match="one ERP per task: expected 3, got 2"):
        record.set_erp([0.5, 0.1])
    with pytest.raises(TypeError):
        record["return"] = [0.0, 0.0, 0.0]  # type: ignore[index]


def test_bad_phase_or_ragged_entries_are_refused():
    with pytest.raises(ValueError, match="phase must be"):
        IterationRecord(1, 0, 0, "warmup", 0, {})
    with pytest.raises(ValueError, match="one value per task"):
        IterationRecord(1, 0, 0, "main", 0, {"return": [1.0], "erp": [None, None]})
