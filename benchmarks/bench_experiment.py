"""The paper's experiment (SPEC §10) on a simulated fleet: the full α × β sweep, random selection,
the pool-share and the validation novelty schedules, several seeds.

    python benchmarks/bench_experiment.py --out .bench/experiment                 # reference predictor
    python benchmarks/bench_experiment.py --model knn --out .bench/experiment-knn  # 10-NN predictor

Builds (once) a lake of ``--rows`` raw rows (40 vehicles, 2 days: ≈ 63k states, ≈ 46k in the training
split), runs the experiment with the reference predictor trained ``--epochs`` epochs (at least
``--min-steps`` steps) per pool, writes runs.csv, table.md, summary.json and the figures under
``--out``, and prints the table. ``--img PREFIX`` also copies the figures to
``docs/img/PREFIX_*.png``. See docs/benchmarks/experiment.md for the runs recorded so far.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

from _machine import commit, machine

from curation.cluster.stage import run_cluster
from curation.experiment import ALPHAS, BETAS, EXPERIMENT_TRAIN, MODELS, run_experiment
from curation.retrain import ModelConfig, TrainConfig
from curation.states import run_states
from curation.synth import SynthConfig, synthesize


def experiment_lake(folder: Path, rows: int) -> Path:
    """The experiment's simulated lake under ``folder`` (40 vehicles, 2 days, seed 11), built and
    clustered once."""
    lake = folder / f"experiment-lake-{rows}"
    if not (lake / "tables" / "clusters").is_dir():
        synthesize(lake, SynthConfig(vehicles=40, days=2, seed=11, rows_target=rows))
        run_states(lake)
        run_cluster(lake)
    return lake


def main() -> None:
    d = EXPERIMENT_TRAIN
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", type=int, default=450_000)
    ap.add_argument("--model", choices=MODELS, default="mlp")
    ap.add_argument("--epochs", type=int, default=d.epochs)
    ap.add_argument("--min-steps", type=int, default=d.min_steps)
    ap.add_argument("--batch", type=int, default=d.batch_size)
    ap.add_argument("--lr", type=float, default=d.lr)
    ap.add_argument("--hidden", type=int, default=d.model.hidden)
    ap.add_argument("--layers", type=int, default=d.model.layers)
    ap.add_argument("--alphas", type=float, nargs="+", default=list(ALPHAS))
    ap.add_argument("--betas", type=float, nargs="+", default=list(BETAS))
    ap.add_argument("--pools", type=float, nargs="+", default=None, help="pool shares (default 0.1 … 0.5)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--candidates", type=float, nargs="+", default=None,
                    help="α candidates of the validation schedule (default: --alphas)")
    ap.add_argument("--schedule-beta", type=float, default=0.2)
    ap.add_argument("--val-share", type=float, default=0.1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--dir", type=Path, default=Path(".bench"))
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--img", default=None, help="copy the figures to docs/img/IMG_*.png")
    args = ap.parse_args()
    lake = experiment_lake(args.dir, args.rows)
    cfg = TrainConfig(epochs=args.epochs, min_steps=args.min_steps, batch_size=args.batch, lr=args.lr,
                      model=ModelConfig(hidden=args.hidden, layers=args.layers))
    t0 = time.perf_counter()
    r = run_experiment(lake, seeds=tuple(args.seeds), alphas=tuple(args.alphas), betas=tuple(args.betas),
                       pool_shares=tuple(args.pools) if args.pools else None, train_config=cfg,
                       workers=args.workers, out_dir=args.out, model=args.model, val_share=args.val_share,
                       schedule_beta=args.schedule_beta,
                       schedule_candidates=tuple(args.candidates) if args.candidates else None)
    wall = time.perf_counter() - t0
    if args.img:
        img = Path(__file__).resolve().parents[1] / "docs" / "img"
        for key in ("figure", "figure_minade10", "figure_curve"):
            src = Path(r.files[key])
            shutil.copyfile(src, img / src.name.replace("experiment", args.img, 1))
    print("command: python benchmarks/bench_experiment.py " + " ".join(sys.argv[1:]))
    print(f"machine: {machine()}; commit {commit()}; wall {wall:.0f} s")
    i = r.info
    print(f"data: {i['train_states']} training states ({i['train_logs']} logs), {i['val_states']} validation "
          f"({i['val_logs']} logs), {i['test_states']} test ({i['test_logs']} logs); {i['clusters_in_train']} "
          f"clusters in the training split; pools {i['pool_sizes']}; constant velocity minADE_5 "
          f"{i['constant_velocity']['minADE_5']:.3f}")
    print(Path(r.files["table"]).read_text())


if __name__ == "__main__":
    main()
