"""Published figures beside a report's own (``sb3-erp metaworld --published FILE``).

A paper reports a method's mean success over seeds with its standard deviation and the number
of seeds; our runs give a set of per-seed means. The two share no seeds, so the comparison is
unpaired: each of our methods' mean with its 95% t-interval over seeds, the difference from each
published mean with Welch's 95% interval and two-sided p (from the published mean, std and seed
count, the std read as a sample std), and whether our mean lies inside the published
mean ± std (the field's reported spread). The file also lists the protocol's differences, which
the report prints under the table, so a regenerated table never loses them.

The file (YAML)::

    source: where the figures come from (paper, table, protocol)
    figures:
      - name: vanilla MT-PPO
        mean: 85.2       # percent
        std: 6.5         # over seeds
        seeds: 10
        methods: [mtppo-vanilla]   # optional: only these of ours are set beside it
    differences:
      - one protocol difference a line
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sb3_erp.experiments.report import ReportError

_TOP_KEYS = {"source", "figures", "differences"}
_FIGURE_KEYS = {"name", "mean", "std", "seeds", "methods"}


@dataclass(frozen=True)
class PublishedFigure:
    """One published result: a method's mean success over seeds (percent), its standard
    deviation over them, the seed count, and which of our methods it is set beside (all when
    ``methods`` is empty)."""

    name: str
    mean: float
    std: float
    seeds: int
    methods: tuple[str, ...] = ()


@dataclass(frozen=True)
class Published:
    """A file of published figures: their source, the figures, and the protocol's differences."""

    source: str
    figures: tuple[PublishedFigure, ...]
    differences: tuple[str, ...] = ()


def _number(path: Path, where: str, key: str, value: Any, integer: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ReportError(f"{path}: {where}: {key} must be a number, got {value!r}")
    if integer and (value != int(value) or value < 1):
        raise ReportError(f"{path}: {where}: {key} must be a whole number of at least 1, got {value!r}")
    return float(value)


def load_published(path: str | Path) -> Published:
    """Read a published-figures file, checking every key.

    :param path: the YAML file (format in the module's docstring).
    :return: its figures.
    :raises ReportError: a missing or unreadable file, an unknown or missing key, a value of the
        wrong kind, a negative std, or two figures of one name.
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ReportError(f"cannot read the published figures {path}: {exc}") from exc
    if not isinstance(data, dict):
        raise ReportError(f"{path}: expected a mapping with keys {sorted(_TOP_KEYS)}, got {type(data).__name__}")
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise ReportError(f"{path}: unknown keys {sorted(unknown)} (known: {sorted(_TOP_KEYS)})")
    source, figures = data.get("source"), data.get("figures")
    if not isinstance(source, str) or not source.strip():
        raise ReportError(f"{path}: source must say where the figures come from")
    if not isinstance(figures, list) or not figures:
        raise ReportError(f"{path}: figures must be a non-empty list")
    parsed = []
    for i, figure in enumerate(figures):
        where = f"figure {i + 1}"
        if not isinstance(figure, dict):
            raise ReportError(f"{path}: {where} must be a mapping with keys {sorted(_FIGURE_KEYS)}")
        unknown = set(figure) - _FIGURE_KEYS
        missing = {"name", "mean", "std", "seeds"} - set(figure)
        problems = [f"unknown keys {sorted(unknown)}"] if unknown else []
        problems += [f"missing keys {sorted(missing)}"] if missing else []
        if problems:
            raise ReportError(f"{path}: {where}: {'; '.join(problems)} (known: {sorted(_FIGURE_KEYS)})")
        name = figure["name"]
        if not isinstance(name, str) or not name.strip():
            raise ReportError(f"{path}: {where}: name must be a non-empty string")
        where = f"figure {name!r}"
        std = _number(path, where, "std", figure["std"])
        if std < 0:
            raise ReportError(f"{path}: {where}: std must not be negative, got {std}")
        methods = figure.get("methods", [])
        if not isinstance(methods, list) or not all(isinstance(m, str) for m in methods):
            raise ReportError(f"{path}: {where}: methods must be a list of method names")
        parsed.append(
            PublishedFigure(
                name,
                _number(path, where, "mean", figure["mean"]),
                std,
                int(_number(path, where, "seeds", figure["seeds"], integer=True)),
                tuple(methods),
            )
        )
    names = [f.name for f in parsed]
    if len(set(names)) < len(names):
        raise ReportError(f"{path}: two figures share a name: {names}")
    differences = data.get("differences", [])
    if not isinstance(differences, list) or not all(isinstance(d, str) for d in differences):
        raise ReportError(f"{path}: differences must be a list of sentences")
    return Published(source.strip(), tuple(parsed), tuple(d.strip() for d in differences))


def mean_interval(values: Sequence[float], level: float = 0.95) -> tuple[float, float, float]:
    """The mean of ``values`` and its two-sided Student-t interval (``nan`` bounds below 2 values).

    :param values: per-seed results.
    :param level: the interval's coverage.
    """
    from scipy import stats

    x = np.asarray(values, dtype=np.float64)
    mean = float(x.mean())
    if len(x) < 2:
        return mean, math.nan, math.nan
    half = float(stats.t.ppf(0.5 + level / 2, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))
    return mean, mean - half, mean + half


def welch(
    values: Sequence[float], mean: float, std: float, seeds: int, level: float = 0.95
) -> tuple[float, float, float, float]:
    """Welch's unequal-variance comparison of per-seed ``values`` with a published mean ± std
    over ``seeds`` seeds: the difference (ours minus theirs), its two-sided interval and p
    (``nan`` below 2 values on either side).

    :param values: our per-seed results.
    :param mean: the published mean.
    :param std: the published standard deviation over seeds, taken as a sample std (ddof 1).
    :param seeds: the published seed count.
    :param level: the interval's coverage.
    """
    from scipy import stats

    x = np.asarray(values, dtype=np.float64)
    difference = float(x.mean()) - mean
    if len(x) < 2 or seeds < 2:
        return difference, math.nan, math.nan, math.nan
    a, b = x.var(ddof=1) / len(x), std**2 / seeds
    se = math.sqrt(a + b)
    if se == 0:
        return difference, difference, difference, 1.0 if difference == 0 else 0.0
    df = (a + b) ** 2 / (a**2 / (len(x) - 1) + b**2 / (seeds - 1))
    half = float(stats.t.ppf(0.5 + level / 2, df)) * se
    p = float(2 * stats.t.sf(abs(difference) / se, df))
    return difference, difference - half, difference + half, p


def _bounds(lo: float, hi: float) -> str:
    return "n/a" if math.isnan(lo) else f"[{lo:.1f}, {hi:.1f}]"


def published_table(means: Mapping[str, Sequence[float]], published: Published) -> list[str]:
    """Markdown lines setting each method's per-seed mean success (percent) beside the published
    figures: per (method, figure), our mean with its 95% t-interval, the published mean ± std
    (seeds), the difference with Welch's 95% interval and p, and whether our mean lies inside
    the published mean ± std; then the source and the protocol's differences.

    :param means: method -> its per-seed mean success over tasks (percent).
    :param published: the figures (:func:`load_published`).
    """
    lines = [
        "Against published figures (unpaired: no seed is shared): our mean success over tasks with its 95% "
        "Student-t interval over seeds; the published mean ± std (seeds); the difference (ours minus published, "
        "points) with Welch's 95% interval and two-sided p, the published std read as a sample std; whether "
        "our mean lies inside the published mean ± std. Below 2 seeds: no interval, no test.",
        "",
        "| method | seeds | mean [95% CI] | published | published mean ± std (seeds) | difference [95% CI] | p "
        "| inside published mean ± std |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for method, values in means.items():
        mean, lo, hi = mean_interval(values)
        for figure in published.figures:
            if figure.methods and method not in figure.methods:
                continue
            difference, dlo, dhi, p = welch(values, figure.mean, figure.std, figure.seeds)
            inside = "yes" if abs(mean - figure.mean) <= figure.std else "no"
            lines.append(
                f"| {method} | {len(values)} | {mean:.1f} {_bounds(lo, hi)} | {figure.name} "
                f"| {figure.mean:.1f} ± {figure.std:.1f} ({figure.seeds}) | {difference:+.1f} {_bounds(dlo, dhi)} "
                f"| {'n/a' if math.isnan(p) else f'{p:.3f}'} | {inside} |"
            )
    lines += ["", f"Published figures: {published.source}"]
    if published.differences:
        lines += ["", "What differs from the published protocol:", "", *(f"- {d}" for d in published.differences)]
    return lines
