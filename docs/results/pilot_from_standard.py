"""A pilot's record from a longer run of the same training: its state after the pilot's budget.

An entry that differs from a standard-budget one only in ``n_timesteps`` (and whose other
settings hold no schedule over the budget) trains bit for bit as the first steps of it, so its
pilot needs no run of its own: this waits until RUN's checkpoint is the one written after the
pilot's last iteration, copies it, and writes the pilot's run folder (its config, the first rows
of RUN's metrics.csv, RUN's run_info.json, the final model from the checkpoint, a NOTE) with
Meta-World's evaluation of that model, then its record as docs/results/sweep.sh writes one.

    python docs/results/pilot_from_standard.py RUN METHOD SEED OUT RECORD_DIR [--config hyperparams/metaworld_mt10.yml]

Run it in the environment and checkout RUN trains with (the code that loads its checkpoint).
"""

from __future__ import annotations

import argparse
import gzip
import json
import shutil
import time
from pathlib import Path

from sb3_erp.common.checkpoint import read_checkpoint
from sb3_erp.experiments.config import budget_dependent_keys, load_config
from sb3_erp.experiments.metaworld_report import evaluate_run
from sb3_erp.experiments.run import make_envs, save_config
from sb3_erp.mt_ppo import MultiTaskPPO


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", help="the longer run's folder (in progress or finished)")
    parser.add_argument("method", help="the pilot's entry")
    parser.add_argument("seed", type=int)
    parser.add_argument("out", help="the pilot's run folder to write")
    parser.add_argument("record", help="where its record goes (e.g. docs/results/metaworld_mt10_pilots/runs)")
    parser.add_argument("--config", default="hyperparams/metaworld_mt10.yml")
    args = parser.parse_args()
    run, out = Path(args.run), Path(args.out)
    config = load_config(args.config, args.method, {"seed": args.seed})
    longer = load_config(args.config, _method_of(run), {"seed": args.seed})
    differ = [k for k, v in config.to_dict().items() if k != "n_timesteps" and longer.to_dict()[k] != v]
    if differ or budget_dependent_keys(config):
        raise SystemExit(f"{args.method} differs from {run}'s entry in {differ or budget_dependent_keys(config)}")
    steps_per_iteration = len(config.envs) * config.n_envs * config.n_steps
    iterations = -(-config.n_timesteps // steps_per_iteration)
    out.mkdir(parents=True, exist_ok=True)
    copy = out / "checkpoint.ckpt"
    while True:  # the checkpoint after the pilot's last iteration (one is written every iteration)
        rows_done = len((run / "metrics.csv").read_text().splitlines()) - 1 if (run / "metrics.csv").is_file() else 0
        if rows_done >= iterations and (run / "checkpoint.ckpt").is_file():
            shutil.copyfile(run / "checkpoint.ckpt", copy)
            try:
                done = read_checkpoint(copy)["data"]["iteration"]
            except Exception:  # caught mid-replace: read again
                done = -1
            if done == iterations:
                break
            if done > iterations:
                raise SystemExit(f"{run} is past iteration {iterations} ({done}): its state there is gone")
        time.sleep(5)
    model = MultiTaskPPO.load_checkpoint(copy, envs=make_envs(config))
    model.save(out / "final_model.zip")
    save_config(config, out / "config.yml")
    rows = (run / "metrics.csv").read_text().splitlines()[: iterations + 1]
    (out / "metrics.csv").write_text("\n".join(rows) + "\n")
    shutil.copyfile(run / "run_info.json", out / "run_info.json")
    note = (
        f"{args.method} seed {args.seed}: the state of {run.name} ({_method_of(run)}, the same training) after "
        f"iteration {iterations} ({config.n_timesteps:,} steps), taken from its checkpoint\n"
    )
    (out / "NOTE").write_text(note)
    evaluate_run(out)
    dest = Path(args.record) / args.method / f"seed{args.seed}"
    dest.mkdir(parents=True, exist_ok=True)
    with open(out / "metrics.csv", "rb") as src, gzip.open(dest / "metrics.csv.gz", "wb", compresslevel=9) as gz:
        gz.write(src.read())
    for name in ("config.yml", "run_info.json", "metaworld_eval.json", "NOTE"):
        shutil.copyfile(out / name, dest / name)
    (dest / "STATUS").write_text("finished\n")
    print(json.dumps(json.loads((dest / "metaworld_eval.json").read_text())["success"]))


def _method_of(run: Path) -> str:
    """The entry a run folder ``<method>/seed<k>`` trains."""
    return run.parent.name


if __name__ == "__main__":
    main()
