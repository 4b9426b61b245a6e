"""Training time of the reference predictor on 10k states (SPEC §9: "trains on CPU in minutes").

    python benchmarks/bench_train.py [--lake DIR] [--states 10000] [--repeats 3]

Builds (or reuses) a simulated lake, trains the default :class:`TrainConfig` on ``--states`` states
of the training logs, and prints the median wall time and the test minADE_5 of the model and of the
constant-velocity baseline.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--lake", help="a clustered lake (default: simulate one in a temporary folder)")
    p.add_argument("--states", type=int, default=10_000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--epochs", type=int, default=30)
    args = p.parse_args()
    from curation.lake import Lake
    from curation.retrain import TrainConfig, compute_metrics, constant_velocity, load_states, test_split_mask
    from curation.retrain import train_reference

    root = Path(args.lake) if args.lake else Path(tempfile.mkdtemp()) / "lake"
    if not args.lake:
        from curation.states import run_states
        from curation.synth import SynthConfig, synthesize

        synthesize(root, SynthConfig(vehicles=8, days=1, seed=3, rows_target=150_000))
        run_states(root)
    s = load_states(Lake(root))
    test = test_split_mask(s.log_id.tolist())
    tr = s.take(np.flatnonzero(~test)[: args.states])
    te = s.take(np.flatnonzero(test))
    cfg = TrainConfig(epochs=args.epochs)
    times, model = [], None
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        model = train_reference(tr.past, tr.v, tr.a, tr.h, tr.fut, cfg)
        times.append(time.perf_counter() - t0)
    assert model is not None
    got = compute_metrics(*model.predict(te.past, te.v, te.a, te.h), te.fut)
    cv = compute_metrics(*constant_velocity(te.v, te.h), te.fut)
    print(f"train states {len(tr)}, test states {len(te)}, {model.meta['epochs']} epochs, {model.meta['steps']} steps")
    print(f"train time: median {statistics.median(times):.1f} s over {len(times)} runs {[round(t, 1) for t in times]}")
    print(f"minADE_5 reference {got['minADE_5']:.3f} m, constant velocity {cv['minADE_5']:.3f} m")
    print(f"minADE_10 reference {got['minADE_10']:.3f} m; MissRate_2_5 {got['MissRate_2_5']:.3f} "
          f"(cv {cv['MissRate_2_5']:.3f})")


if __name__ == "__main__":
    main()
