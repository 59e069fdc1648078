"""Published figures beside a Meta-World report: the file's checks, the intervals and Welch's
test against hand computations and scipy, the report's table and the command's errors."""

import json
import math

import pytest

from sb3_erp.experiments.cli import main
from sb3_erp.experiments.metaworld_report import write_metaworld_report
from sb3_erp.experiments.published import Published, PublishedFigure, load_published, mean_interval, welch
from sb3_erp.experiments.report import ReportError

# The command line and the harness behind it (pytest -m harness; -m 'not slow and not harness': the library).
pytestmark = pytest.mark.harness

FIGURES = """
source: a paper's table
figures:
  - {name: vanilla, mean: 85.2, std: 6.5, seeds: 10, methods: [ours]}
  - {name: best, mean: 97.2, std: 3.1, seeds: 10}
differences:
  - another simulator version
"""


def test_mean_interval_and_welch_by_hand():
    """78, 76, 80 against 85.2 ± 6.5 over 10 seeds: the t-interval of the mean and Welch's
    difference, interval and p, by hand and by scipy's own Welch test."""
    stats = pytest.importorskip("scipy.stats")
    mean, lo, hi = mean_interval([78.0, 76.0, 80.0])
    half = 4.302653 * 2.0 / math.sqrt(3)  # t(0.975, 2 df) x sample std 2 / sqrt(3)
    assert mean == 78.0 and lo == pytest.approx(78 - half, abs=1e-4) and hi == pytest.approx(78 + half, abs=1e-4)
    difference, dlo, dhi, p = welch([78.0, 76.0, 80.0], 85.2, 6.5, 10)
    a, b = 4.0 / 3, 6.5**2 / 10  # each side's variance of its mean
    se = math.sqrt(a + b)
    df = (a + b) ** 2 / (a**2 / 2 + b**2 / 9)  # Welch-Satterthwaite: 10.76
    assert df == pytest.approx(10.756, abs=1e-3)
    assert difference == pytest.approx(-7.2)
    assert dhi - difference == pytest.approx(stats.t.ppf(0.975, df) * se)
    assert difference - dlo == pytest.approx(dhi - difference)
    reference = stats.ttest_ind_from_stats(78.0, 2.0, 3, 85.2, 6.5, 10, equal_var=False)
    assert p == pytest.approx(reference.pvalue) and 0.01 < p < 0.02
    # One seed: a mean, no interval and no test.
    assert math.isnan(mean_interval([77.8])[1]) and math.isnan(welch([77.8], 85.2, 6.5, 10)[3])


def test_the_file_loads_and_every_bad_key_is_named(tmp_path):
    good = tmp_path / "published.yml"
    good.write_text(FIGURES)
    published = load_published(good)
    assert published.source == "a paper's table" and published.differences == ("another simulator version",)
    assert published.figures == (PublishedFigure("vanilla", 85.2, 6.5, 10, ("ours",)), PublishedFigure("best", 97.2, 3.1, 10))
    bad = tmp_path / "bad.yml"
    for text, message in [
        (FIGURES.replace("differences:", "notes:"), "unknown keys ['notes']"),
        (FIGURES.replace("seeds: 10, methods", "runs: 10, methods"), "unknown keys ['runs']; missing keys ['seeds']"),
        (FIGURES.replace("mean: 85.2", "mean: high"), "figure 'vanilla': mean must be a number, got 'high'"),
        (FIGURES.replace("std: 3.1", "std: -3.1"), "figure 'best': std must not be negative"),
        (FIGURES.replace("seeds: 10, methods", "seeds: 2.5, methods"), "seeds must be a whole number"),
        (FIGURES.replace("name: best", "name: vanilla"), "two figures share a name"),
        (FIGURES.replace("source: a paper's table", ""), "source must say where the figures come from"),
        ("[1, 2]", "expected a mapping"),
    ]:
        bad.write_text(text)
        with pytest.raises(ReportError, match=r"bad\.yml") as info:
            load_published(bad)
        assert message in str(info.value)
    with pytest.raises(ReportError, match="cannot read the published figures"):
        load_published(tmp_path / "missing.yml")


def _records(root, rates):
    """Committed-record folders (``metaworld_eval.json``, no model) with these mean successes."""
    for method, seeds in rates.items():
        for seed, rate in enumerate(seeds):
            run = root / method / f"seed{seed}"
            run.mkdir(parents=True)
            (run / "STATUS").write_text("finished\n")
            (run / "config.yml").write_text("envs: [CartPole-v1]\nn_envs: 4\nn_steps: 500\npolicy: SharedMlpPolicy\n")
            (run / "metrics.csv").write_text("iteration,episodes,timesteps,phase,task,a/success_rate\n1,4,2000,main,all,0.5\n")
            (run / "metaworld_eval.json").write_text(
                json.dumps({"success": {"a": rate}, "mean_success": rate, "timesteps": 2000, "wall_time_s": 60.0})
            )


def test_report_sets_each_method_beside_the_figures_it_names(tmp_path):
    _records(tmp_path / "runs", {"ours": [0.78, 0.76, 0.80], "other": [0.5]})
    (tmp_path / "published.yml").write_text(FIGURES)
    text = write_metaworld_report(
        tmp_path / "runs", tmp_path / "out", evaluate=False, bootstrap_reps=200, published=tmp_path / "published.yml"
    )
    _, _, _, p = welch([78.0, 76.0, 80.0], 85.2, 6.5, 10)
    lines = text.splitlines()
    assert f"| ours | 3 | 78.0 [73.0, 83.0] | vanilla | 85.2 ± 6.5 (10) | -7.2 [-12.4, -2.0] | {p:.3f} | no |" in lines
    assert any(line.startswith("| ours | 3 | 78.0 [73.0, 83.0] | best | 97.2 ± 3.1 (10) | -19.2 [") for line in lines)
    # "vanilla" names only ours; "best" names none, so every method; one seed: no interval, no test.
    assert not any(line.startswith("| other | 1 | 50.0 n/a | vanilla |") for line in lines)
    assert "| other | 1 | 50.0 n/a | best | 97.2 ± 3.1 (10) | -47.2 n/a | n/a | no |" in lines
    assert "Published figures: a paper's table" in lines and "- another simulator version" in lines
    assert (tmp_path / "out" / "metaworld.md").read_text() == text
    # Inside the spread: 80 against 85.2 ± 6.5 is, 78 against 97.2 ± 3.1 is not.
    near = Published("p", (PublishedFigure("near", 84.0, 6.5, 10),))
    text = write_metaworld_report(tmp_path / "runs", tmp_path / "out", evaluate=False, bootstrap_reps=200, published=near)
    assert "| ours | 3 | 78.0 [73.0, 83.0] | near | 84.0 ± 6.5 (10) | -6.0 [" in text and "| yes |" in text


def test_the_command_names_a_bad_file_before_it_evaluates_anything(tmp_path, capsys):
    _records(tmp_path / "runs", {"ours": [0.78]})
    (tmp_path / "bad.yml").write_text(FIGURES.replace("mean: 97.2", "mean: [97.2]"))
    assert main(["metaworld", str(tmp_path / "runs"), "--no-evaluate", "--published", str(tmp_path / "bad.yml")]) == 2
    assert "figure 'best': mean must be a number" in capsys.readouterr().err
    assert not (tmp_path / "runs" / "metaworld.md").exists()
