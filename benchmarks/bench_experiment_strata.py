"""Where active and random selection differ in the experiment (SPEC §10): test minADE_5 split by how
many training states share each test state's cluster, with coverage and each stratum's contribution
to the overall difference.

    python benchmarks/bench_experiment_strata.py --out .bench/strata-mlp
    python benchmarks/bench_experiment_strata.py --model knn --out .bench/strata-knn

Same lake, splits, selection seeds and training budget as ``bench_experiment.py`` (the lake is built
once under ``--dir``); random selection and active selection at each ``--alphas`` with one ``--beta``.
Writes ``strata.csv`` and ``strata.md`` under ``--out`` and prints the table; the result is recorded
in docs/benchmarks/experiment.md.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

from _machine import commit, machine
from bench_experiment import experiment_lake

from curation.experiment import EXPERIMENT_TRAIN, MODELS, POOL_SHARES
from curation.experiment.strata import run_strata, strata_markdown


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", type=int, default=450_000)
    ap.add_argument("--model", choices=MODELS, default="mlp")
    ap.add_argument("--alphas", type=float, nargs="+", default=[0.0, 0.4, 1.0])
    ap.add_argument("--beta", type=float, default=0.2)
    ap.add_argument("--pools", type=float, nargs="+", default=list(POOL_SHARES))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--dir", type=Path, default=Path(".bench"))
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    lake = experiment_lake(args.dir, args.rows)
    t0 = time.perf_counter()
    rows = run_strata(lake, seeds=tuple(args.seeds), alphas=tuple(args.alphas), beta=args.beta,
                      pool_shares=tuple(args.pools), train_config=EXPERIMENT_TRAIN, model=args.model,
                      workers=args.workers)
    wall = time.perf_counter() - t0
    args.out.mkdir(parents=True, exist_ok=True)
    with (args.out / "strata.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    table = strata_markdown(rows)
    (args.out / "strata.md").write_text(table)
    print("command: python benchmarks/bench_experiment_strata.py " + " ".join(sys.argv[1:]))
    print(f"machine: {machine()}; commit {commit()}; wall {wall:.0f} s")
    print(table)


if __name__ == "__main__":
    main()
