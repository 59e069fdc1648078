"""``sb3-erp scaling``: the cost of many tasks and wide modules, cell by cell, into a table and a plot.

Each cell (method x tasks x width) is one ``sb3-erp bench --tasks N --width W`` in its own
process, so its peak RSS is its own; the reacher arms are cycled 2/3/4-DoF to N tasks. Results
are appended to ``<out>/scaling.jsonl`` as each cell finishes, and cells already there are
skipped: an interrupted sweep resumes where it stopped. The table (``<out>/scaling.md``) and the
plot (``<out>/scaling.png``) are rewritten from the whole file, and the table also goes into a
document between the markers ``<!-- scaling:start -->`` and ``<!-- scaling:end -->``.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

TASKS = (3, 10, 30, 50)
WIDTHS = (2, 64, 256)
METHODS = ("erp-bpnn", "random-mlp", "mtppo")
#: BPNN cells with more stacked units (tasks x width) are left out: every module reads every
#: other, so 30 x 256 holds 470 MB per stacked layer and needs minutes an iteration.
MAX_BPNN_UNITS = 3200
#: The naive stock-SB3 loop is timed in the RANDOM-MLP cell of each size (its iteration does not
#: depend on the method: one stock PPO per task of the same widths) and, for MTPPO, in its own
#: cells (its stock composition, one PPO over every task's envs, does other work).
NAIVE_METHOD = "random-mlp"
OWN_NAIVE = ("mtppo",)
START, END = "<!-- scaling:start -->", "<!-- scaling:end -->"


def cells(
    tasks: Sequence[int] = TASKS, widths: Sequence[int] = WIDTHS, methods: Sequence[str] = METHODS
) -> list[tuple[str, int, int]]:
    """The sweep's (method, tasks, width) cells, BPNN's beyond :data:`MAX_BPNN_UNITS` left out."""
    return [(m, n, w) for m in methods for n in tasks for w in widths if not (m.endswith("bpnn") and n * w > MAX_BPNN_UNITS)]


def run_cell(method: str, tasks: int, width: int, iterations: int, warmup: int, timeout: float) -> dict[str, Any]:
    """One cell's ``sb3-erp bench`` in a fresh process: its JSON figures, or an ``error``."""
    command = [
        sys.executable, "-m", "sb3_erp.experiments.cli", "bench",
        "--method", method, "--tasks", str(tasks), "--width", str(width),
        "--iterations", str(iterations), "--warmup", str(warmup),
    ]  # fmt: skip
    if method.endswith("bpnn"):
        command.append("--batched-evaluation")  # the setting recommended at scale
    if method != NAIVE_METHOD and method not in OWN_NAIVE:
        command.append("--no-naive")
    cell: dict[str, Any] = {"method": method, "tasks": tasks, "width": width}
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        return {**cell, "error": f"timed out after {timeout:.0f} s"}
    lines = done.stdout.strip().splitlines()
    if done.returncode != 0 or not lines:
        return {**cell, "error": (done.stderr.strip().splitlines() or ["no output"])[-1]}
    return {**cell, **json.loads(lines[-1])}


def load(path: Path) -> list[dict[str, Any]]:
    """The cells recorded in ``path`` (a JSON object per line)."""
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def table(results: list[dict[str, Any]]) -> str:
    """The scaling table in Markdown: seconds an iteration and per task, speedup, peak RSS (MTPPO
    against its own stock composition, the others against one stock PPO per task)."""
    naive = {(r["tasks"], r["width"]): r.get("naive_seconds_per_iteration") for r in results if r["method"] == NAIVE_METHOD}
    lines = [
        "| method | tasks | width | s/iter | ms per task | naive s/iter | speedup | fraction of numpy matmul | peak RSS MB |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in sorted(
        results, key=lambda r: (METHODS.index(r["method"]) if r["method"] in METHODS else 9, r["width"], r["tasks"])
    ):
        if "error" in r:
            lines.append(f"| {r['method']} | {r['tasks']} | {r['width']} | {r['error']} | | | | | |")
            continue
        seconds = r["seconds_per_iteration"]
        base = r.get("naive_seconds_per_iteration") if r["method"] in OWN_NAIVE else naive.get((r["tasks"], r["width"]))
        fraction = r.get("fraction_of_numpy_matmul")
        lines.append(
            f"| {r['method']} | {r['tasks']} | {r['width']} | {seconds:.3f} | {1000 * seconds / r['tasks']:.1f} "
            f"| {'' if base is None else f'{base:.3f}'} | {'' if base is None else f'{base / seconds:.2f}'} "
            f"| {'' if fraction is None else f'{fraction:.2f}'} | {r['peak_rss_mb']:.0f} |"
        )
    return "\n".join(lines)


def plot(results: list[dict[str, Any]], path: Path) -> None:
    """Milliseconds per task against tasks, a line per method and width (log scales)."""
    from sb3_erp.experiments.figures import pyplot as _pyplot

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    done = [r for r in results if "error" not in r]
    for method in METHODS:
        for width in WIDTHS:
            rows = sorted((r["tasks"], 1000 * r["seconds_per_iteration"] / r["tasks"]) for r in done
                          if r["method"] == method and r["width"] == width)  # fmt: skip
            if rows:
                ax.plot(*zip(*rows), marker="o", label=f"{method} x{width}",
                        linestyle={"erp-bpnn": "-", "random-mlp": "--", "mtppo": ":"}.get(method, "-"))  # fmt: skip
    for method, marker, name in ((NAIVE_METHOD, "x", "naive SB3"), *((m, "+", f"naive {m}") for m in OWN_NAIVE)):
        naive = sorted((r["tasks"], r["width"], 1000 * r["naive_seconds_per_iteration"] / r["tasks"]) for r in done
                       if r["method"] == method and r.get("naive_seconds_per_iteration"))  # fmt: skip
        for width in WIDTHS:
            rows = [(n, ms) for n, w, ms in naive if w == width]
            if rows:
                ax.plot(*zip(*rows), marker=marker, color="grey", alpha=0.6, label=f"{name} x{width}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xticks(TASKS, [str(n) for n in TASKS])
    ax.set_xlabel("tasks")
    ax.set_ylabel("ms per task and iteration")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_into(document: Path, text: str) -> None:
    """Replace what sits between :data:`START` and :data:`END` in ``document`` with ``text``."""
    content = document.read_text()
    if START not in content or END not in content:
        raise ValueError(f"{document} has no {START} ... {END} markers")
    head, rest = content.split(START, 1)
    _, tail = rest.split(END, 1)
    document.write_text(f"{head}{START}\n{text}\n{END}{tail}")


def sweep(
    out: Path,
    iterations: int = 2,
    warmup: int = 1,
    tasks: Sequence[int] = TASKS,
    widths: Sequence[int] = WIDTHS,
    methods: Sequence[str] = METHODS,
    document: Path | None = None,
    timeout: float = 3600.0,
) -> list[dict[str, Any]]:
    """Run the cells not yet in ``<out>/scaling.jsonl``, then write the table, the plot and ``document``.

    :param out: folder of ``scaling.jsonl``, ``scaling.md`` and ``scaling.png``.
    :param iterations: timed iterations per cell.
    :param warmup: untimed iterations per cell first.
    :param tasks: task counts.
    :param widths: module widths (``W x 2`` tanh units).
    :param methods: config entries of ``hyperparams/reacher.yml``.
    :param document: a Markdown file whose scaling markers receive the table.
    :param timeout: seconds before a cell is recorded as timed out.
    """
    out.mkdir(parents=True, exist_ok=True)
    path = out / "scaling.jsonl"
    done = {(r["method"], r["tasks"], r["width"]) for r in load(path) if "error" not in r}
    for method, n, width in cells(tasks, widths, methods):
        if (method, n, width) in done:
            continue
        print(f"scaling: {method} {n} tasks x {width} ...", flush=True)
        result = run_cell(method, n, width, iterations, warmup, timeout)
        print(f"scaling: {method} {n} x {width}: {result.get('seconds_per_iteration', result.get('error'))}", flush=True)
        with path.open("a") as f:
            f.write(json.dumps(result) + "\n")
    results = load(path)
    # A cell that failed and then succeeded keeps its success only.
    latest: dict[tuple[str, int, int], dict[str, Any]] = {}
    for r in results:
        key = (r["method"], r["tasks"], r["width"])
        if "error" not in r or key not in latest:
            latest[key] = r
    results = list(latest.values())
    text = table(results)
    (out / "scaling.md").write_text(text + "\n")
    plot(results, out / "scaling.png")
    if document is not None:
        write_into(document, text)
    return results
