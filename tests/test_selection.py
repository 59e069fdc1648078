"""Task selection callbacks beyond ERP: each picks what its definition says on a
scripted history."""

from types import SimpleNamespace

import numpy as np
import pytest

from sb3_erp.mt_ppo.task_selection import (
    RoundRobinTaskCallback,
    TSCLOnlineCallback,
    TSCLSamplingCallback,
    TSCLWindowCallback,
    choose,
)


def _record(iteration, scores, phase="main", task=0):
    return {"iteration": iteration, "phase": phase, "task": task, "return_norm": list(scores), "return": list(scores)}


def _stub(history, seed=0):
    stub = SimpleNamespace(history=history, n_tasks=3, task_rng=np.random.default_rng(seed))
    stub.request_task = lambda t: setattr(stub, "requested", t)
    return stub


# Jumpstart (one task recorded per iteration), then three main-loop iterations, every task recorded.
SCRIPTED = [
    _record(1, [0.0, None, None], "jumpstart"),
    _record(2, [None, 0.0, None], "jumpstart", 1),
    _record(3, [None, None, 0.0], "jumpstart", 2),
    _record(4, [1.0, 0.0, 0.0]),
    _record(5, [1.0, 2.0, 0.0]),
    _record(6, [1.0, 2.0, 1.0]),
]


def test_round_robin_trains_the_next_task():
    callback = RoundRobinTaskCallback()
    callback.model = _stub(SCRIPTED)
    assert [callback.select({"task": t}) for t in (2, 0, 1)] == [0, 1, 2]


def test_online_teacher_is_a_moving_average_of_score_changes():
    callback = TSCLOnlineCallback(alpha=0.5, selection="argmax")
    callback.model = _stub(SCRIPTED)
    # Changes from the last jumpstart scores (0, 0, 0): (1, 0, 0), (0, 2, 0), (0, 0, 1).
    # Q: (0.5, 0, 0) -> (0.25, 1, 0) -> (0.125, 0.5, 0.5); argmax ties go to the lowest index.
    assert callback.select(SCRIPTED[-1]) == 1
    assert callback.last_signal == pytest.approx([0.125, 0.5, 0.5])
    falling = [*SCRIPTED, _record(7, [1.0, -2.0, 1.0])]
    callback.model = _stub(falling)
    callback.select(falling[-1])  # Q_1 = 0.5 + 0.5 * (-4 - 0.5) = -1.75
    assert callback.last_signal == pytest.approx([0.0625, -1.75, 0.25])
    absolute = TSCLOnlineCallback(alpha=0.5, selection="argmax", absolute=True)
    absolute.model = _stub(falling)
    assert absolute.select(falling[-1]) == 1  # |Q|: forgetting counts as progress


def test_window_teacher_is_the_slope_of_the_last_scores():
    history = [_record(k, [float(k), 2.0 * k, 5.0]) for k in range(1, 9)]
    history[-1]["return_norm"][2] = 100.0  # task 2 jumps at the last iteration only
    callback = TSCLWindowCallback(window=3, selection="argmax")
    callback.model = _stub(history)
    # Slopes over iterations 6-8: 1, 2 and (100 - 5) / 2 = 47.5 (least squares of 5, 5, 100).
    assert callback.select(history[-1]) == 2
    assert callback.last_signal == pytest.approx([1.0, 2.0, 47.5])
    wide = TSCLWindowCallback(window=8, selection="argmax")
    wide.model = _stub(history)
    wide.select(history[-1])
    assert wide.last_signal[2] == pytest.approx(np.polyfit(range(1, 9), [5.0] * 7 + [100.0], 1)[0])
    # A task with fewer than two scores gets slope 1, as in TSCL.
    lone = TSCLWindowCallback(window=3, selection="argmax")
    lone.model = _stub([_record(1, [0.0, None, None], "jumpstart")])
    lone.select({})
    assert lone.last_signal == [1.0, 1.0, 1.0]


def test_sampling_teacher_draws_one_recent_change_per_task():
    # Changes: task 0 always +1, task 1 always 0, task 2 alternately +5 and -5.
    history = [_record(0, [0.0, 0.0, 0.0], "jumpstart")]
    for k in range(1, 11):
        history.append(_record(k, [float(k), 0.0, 5.0 if k % 2 else 0.0]))
    callback = TSCLSamplingCallback(window=4, epsilon=0.0)
    callback.model = _stub(history, seed=3)
    picks = np.bincount([callback.select(history[-1]) for _ in range(600)], minlength=3)
    # Task 2 wins when it draws +5 (half of its last four changes), else task 0 (+1 > 0 and > -5).
    assert picks[1] == 0
    assert picks[2] / 600 == pytest.approx(0.5, abs=0.07)
    first = TSCLSamplingCallback(window=4, epsilon=0.0)
    first.model = _stub(history[:1])
    first.select({})
    assert first.last_signal == [1.0, 1.0, 1.0]  # nothing recorded yet


def test_teachers_replay_exactly_from_the_history():
    """A resumed run's fresh callback makes the same choices: all state comes from the history and
    the model's task_rng."""
    history = [_record(0, [0.0, 0.0, 0.0], "jumpstart")]
    rng = np.random.default_rng(1)
    for k in range(1, 30):
        history.append(_record(k, rng.normal(size=3).tolist()))
    for make in (
        lambda: TSCLOnlineCallback(),
        lambda: TSCLWindowCallback(),
        lambda: TSCLSamplingCallback(),
    ):
        choices = []
        for _ in range(2):
            callback = make()
            callback.model = _stub(history, seed=11)
            choices.append([callback.select(history[-1]) for _ in range(20)])
        assert choices[0] == choices[1]


def test_choose_policies():
    rng = np.random.default_rng(0)
    assert choose([0.0, 3.0, 3.0], "argmax", rng, 1.0, 0.1) == 1
    picks = np.bincount([choose([0.0, 1.0, 0.5], "epsilon", rng, 1.0, 0.3) for _ in range(4000)], minlength=3)
    assert picks[1] / 4000 == pytest.approx(0.8, abs=0.03)
    with pytest.raises(ValueError, match="alpha"):
        TSCLOnlineCallback(alpha=0.0)
    with pytest.raises(ValueError, match="selection"):
        TSCLWindowCallback(selection="thompson")


def _erp_of(history, returns, n_tasks=2, window=3, task_names=("a", "b")):
    from sb3_erp.mt_ppo.task_selection import ERPCallback

    callback = ERPCallback(window=window, returns=returns)
    callback.model = SimpleNamespace(history=history, n_tasks=n_tasks, task_names=list(task_names))
    return callback.erp()


def test_scaled_progress_is_the_same_for_a_task_at_any_reward_scale():
    """Task b's raw returns are task a's times 100: the raw slopes differ 100-fold, the scaled
    ones (slope over the task's own recent spread) are equal, and equal slope / sample std."""
    rng = np.random.default_rng(0)
    a = np.cumsum(rng.normal(1.0, 2.0, 40))
    history = [
        {"iteration": i + 1, "phase": "main", "task": 0, "return": [a[i], 100 * a[i]], "return_norm": [0.0, 0.0]}
        for i in range(40)
    ]
    raw = _erp_of(history, "raw")
    scaled = _erp_of(history, "scaled")
    assert raw[1] == pytest.approx(100 * raw[0])
    assert scaled[0] == pytest.approx(scaled[1])
    recent = a[-30:]  # window 3 x SPREAD_WINDOWS 10
    expected = np.polyfit(np.arange(38, 41), a[-3:], 1)[0] / np.std(recent, ddof=1)
    assert scaled[0] == pytest.approx(expected)


def test_success_progress_reads_the_success_rate_and_names_a_task_without_one():
    history = [
        {"iteration": i, "phase": "main", "task": 0, "success_rate": [0.1 * i, None], "return": [0.0, 0.0]}
        for i in range(1, 6)
    ]
    with pytest.raises(ValueError, match="'b' records no success rate"):
        _erp_of(history, "success")
    for record in history:
        record["success_rate"][1] = 0.5
    assert _erp_of(history, "success") == pytest.approx([0.1, 0.0])


def test_the_teachers_refuse_the_scaled_signal():
    with pytest.raises(ValueError, match="'scaled' is ERP's signal"):
        TSCLWindowCallback(returns="scaled")


@pytest.mark.parametrize(
    "selector, warns",
    [("erp", True), ("random", False), ("scripted", False), ("erp-window-2", False)],
)
def test_a_jumpstart_shorter_than_the_window_warns_only_where_the_selector_needs_it(selector, warns, recwarn):
    """The Python API and the command line share one check (learn's): ERP's window needs that many
    jumpstart iterations per task; a random or scripted choice needs none."""
    from sb3_erp import ERPCallback, RandomTaskCallback, ScriptedTaskCallback
    from tests.test_mt_ppo import StopAfter, small_model

    callback = {
        "erp": ERPCallback(window=5),
        "random": RandomTaskCallback(),
        "scripted": ScriptedTaskCallback([1]),
        "erp-window-2": ERPCallback(window=2),
    }[selector]
    model = small_model(jumpstart=2)
    model.learn(10**9, callback=[callback, StopAfter(7)])
    messages = [str(w.message) for w in recwarn if "shorter than" in str(w.message)]
    if warns:
        assert messages == [
            "jumpstart_iterations (2) is shorter than ERPCallback's window (5): its choice fits a slope to 5 returns "
            "of every task, so until every task has them it picks at random among those without one. For the rule "
            "from the first choice, give jumpstart_iterations >= 5 or a smaller window."
        ]
    else:
        assert messages == []
    # a second learn() of the same model, in its main loop already, says nothing again
    before = len(recwarn)
    model.learn(10**9, callback=[callback, StopAfter(8)])
    assert not [w for w in list(recwarn)[before:] if "shorter than" in str(w.message)]


def test_the_command_line_takes_a_short_jumpstart_for_a_random_choice():
    from sb3_erp.experiments.config import validate

    for selection in ("random", "erp"):
        config = validate(
            {
                "envs": ["CartPole-v1", "Acrobot-v1"],
                "n_timesteps": 1000,
                "jumpstart_iterations": 2,
                "task_selection": selection,
            }
        )
        assert config.jumpstart_iterations == 2


def _success_record(iteration, rates, phase="main", task=0):
    return {"iteration": iteration, "phase": phase, "task": task, "success_rate": list(rates), "return_norm": [0.0] * 3}


def _success_stub(history, seed=0):
    stub = _stub(history, seed)
    stub.task_names = ["a", "b", "c"]
    return stub


# Task 0 climbs 0 -> 0.4 over the window, task 1 stays at 0.3, task 2 is solved (0.95).
CLIMB = [_success_record(i, [0.1 * (i - 1), 0.3, 0.95]) for i in range(1, 6)]


def test_success_progress_draws_what_its_rule_says():
    from sb3_erp import SuccessProgressCallback

    callback = SuccessProgressCallback(window=5, rule="progress", floor=0.2, solved_threshold=0.9, solved_rate=0.25)
    callback.model = _success_stub(CLIMB)
    signal, solved = callback.signals()
    # progress: the fitted change over the window: 0.4, 0 and 0
    assert signal == pytest.approx([0.4, 0.0, 0.0]) and solved.tolist() == [False, False, True]
    # the solved task 0.25 / 3; the rest, 11/12, split 0.2 uniformly over the two unsolved tasks and
    # 0.8 by signal (all to task 0)
    rest = 1 - 0.25 / 3
    p = callback.probabilities()
    assert p == pytest.approx([rest * (0.1 + 0.8), rest * 0.1, 0.25 / 3])
    draws = np.bincount([callback.select(CLIMB[-1]) for _ in range(6000)], minlength=3) / 6000
    assert draws == pytest.approx(p, abs=0.02)
    assert callback.last_probabilities == pytest.approx(p)
    hard = SuccessProgressCallback(window=5, rule="difficulty", floor=0.0, solved_rate=0.0)
    hard.model = _success_stub(CLIMB)
    # difficulty: 1 - mean success, 0.8 and 0.7; the solved task never drawn
    assert hard.probabilities() == pytest.approx([0.8 / 1.5, 0.7 / 1.5, 0.0])


def test_success_progress_ranks_and_staleness_as_plr():
    """PLR's rank prioritisation reads only the order of the signals; its staleness share goes to
    the tasks that have not trained for longest."""
    from sb3_erp import SuccessProgressCallback

    rest = 1 - 0.25 / 3  # task 2 is solved, as above
    ranked = SuccessProgressCallback(prioritization="rank", rank_temperature=0.1)
    ranked.model = _success_stub(CLIMB)
    # signals 0.4 and 0.0: ranks 1 and 2, weights 1 and (1/2) ** 10
    share = np.array([1.0, 2.0**-10]) / (1 + 2.0**-10)
    assert ranked.probabilities()[:2] == pytest.approx(rest * (0.1 + 0.8 * share))
    # Task 1 climbing 0.2, then 0.01, over the window (task 0: 0.4): the same order and the same draw,
    # where the proportional rule moves.
    for climb_b in (0.05, 0.0025):
        history = [_success_record(i, [0.1 * (i - 1), 0.3 + climb_b * (i - 1), 0.95]) for i in range(1, 6)]
        ranked.model = _success_stub(history)
        assert ranked.probabilities()[:2] == pytest.approx(rest * (0.1 + 0.8 * share))
        proportional = SuccessProgressCallback()
        proportional.model = _success_stub(history)
        weights = np.array([0.4, 4 * climb_b]) / (0.4 + 4 * climb_b)
        assert proportional.probabilities()[:2] == pytest.approx(rest * (0.1 + 0.8 * weights))
    stale = SuccessProgressCallback(staleness=0.5)
    stale.model = _success_stub(CLIMB)  # task 0 trained at every iteration, tasks 1 and 2 never
    assert stale.stalenesses().tolist() == [0, 5, 5]
    # by signal: all to task 0; by staleness: all to task 1 (task 2 is solved): half each
    assert stale.probabilities()[:2] == pytest.approx(rest * (0.1 + 0.8 * np.array([0.5, 0.5])))
    with pytest.raises(ValueError, match="prioritization must be one of"):
        SuccessProgressCallback(prioritization="softmax")
    with pytest.raises(ValueError, match="staleness must be in"):
        SuccessProgressCallback(staleness=2.0)


def test_success_progress_explores_unrecorded_tasks_and_goes_uniform_when_all_are_solved():
    from sb3_erp import SuccessProgressCallback

    callback = SuccessProgressCallback(window=3)
    jumpstart = [_success_record(1, [0.0, None, None], "jumpstart"), _success_record(2, [0.2, None, None], "jumpstart")]
    callback.model = _success_stub(jumpstart)
    signal, _ = callback.signals()
    assert signal.tolist() == pytest.approx([0.2, 1.0, 1.0])  # fewer than two records: the largest signal
    solved = [_success_record(i, [1.0, 0.95, 0.9]) for i in range(1, 4)]
    callback.model = _success_stub(solved)
    assert callback.probabilities() == pytest.approx([1 / 3] * 3)
    none = [_success_record(i, [0.5, None, 0.5]) for i in range(1, 4)]
    callback.model = _success_stub(none)
    with pytest.raises(ValueError, match="task 'b' records no success rate"):
        callback.signals()
    with pytest.raises(ValueError, match="success_rule must be one of"):
        SuccessProgressCallback(rule="hardest")


def test_the_command_line_builds_the_success_selector_and_checks_its_keys():
    from sb3_erp import SuccessProgressCallback
    from sb3_erp.experiments.config import ConfigError, validate
    from sb3_erp.experiments.run import make_selector

    entry = {"envs": ["CartPole-v1", "Acrobot-v1"], "n_timesteps": 1000, "task_selection": "success-progress"}
    selector = make_selector(validate({**entry, "success_rule": "difficulty", "floor": 0.5, "window": 4}))
    assert isinstance(selector, SuccessProgressCallback)
    assert (selector.rule, selector.floor, selector.success_window) == ("difficulty", 0.5, 4)
    plr = make_selector(validate({**entry, "prioritization": "rank", "rank_temperature": 0.3, "staleness": 0.1}))
    assert (plr.prioritization, plr.rank_temperature, plr.staleness) == ("rank", 0.3, 0.1)
    with pytest.raises(ConfigError, match="rank_temperature must be > 0"):
        validate({**entry, "rank_temperature": 0.0})
    with pytest.raises(ConfigError, match="floor must be in"):
        validate({**entry, "floor": 1.5})
