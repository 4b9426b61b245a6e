"""The paper's experiment (SPEC §10) on a simulated fleet, with models trained in proportion to the
pool size (a fixed number of epochs), so that larger pools can show their data.

    python benchmarks/bench_experiment.py --out .bench/experiment-epochs        # ~60k states, 3 seeds

Writes the experiment's outputs (runs.csv, table.md, summary.json, figures) under ``--out`` and
prints the table; see docs/benchmarks/experiment.md for the runs recorded so far.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from _machine import commit, machine

from curation.cluster.stage import run_cluster
from curation.experiment import run_experiment
from curation.retrain import ModelConfig, TrainConfig
from curation.states import run_states
from curation.synth import SynthConfig, synthesize


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", type=int, default=450_000)
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--betas", type=float, nargs="+", default=[0.2, 0.6, 1.0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--dir", type=Path, default=Path(".bench"))
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    lake = args.dir / f"experiment-lake-{args.rows}"
    if not (lake / "tables" / "clusters").is_dir():
        synthesize(lake, SynthConfig(vehicles=40, days=2, seed=11, rows_target=args.rows))
        run_states(lake)
        run_cluster(lake)
    cfg = TrainConfig(epochs=args.epochs, min_steps=0, batch_size=256, model=ModelConfig(hidden=128, layers=2))
    t0 = time.perf_counter()
    r = run_experiment(lake, seeds=tuple(args.seeds), betas=tuple(args.betas), train_config=cfg,
                       workers=args.workers, out_dir=args.out)
    print(f"command: python benchmarks/bench_experiment.py --rows {args.rows} --epochs {args.epochs} "
          f"--betas {' '.join(map(str, args.betas))} --seeds {' '.join(map(str, args.seeds))} --out {args.out}")
    print(f"machine: {machine()}; commit {commit()}; wall {time.perf_counter() - t0:.0f} s")
    print(Path(r.files["table"]).read_text())


if __name__ == "__main__":
    main()
