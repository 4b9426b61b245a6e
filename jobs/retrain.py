#!/usr/bin/env python
"""Retraining job: what a scheduler runs when the labels of a manifest land (SPEC §9).

    python jobs/retrain.py --lake /data/lake --manifest /data/lake/manifests/<run_id>/manifest.parquet
    python jobs/retrain.py --lake /data/lake --command 'python my_train.py {train_manifest} {test_manifest} {output_dir}'

Prints the run summary as JSON on stdout; exits 0 on success, 1 when the run failed (it is then
recorded in ``runs`` with status 'failed'), 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

from curation.errors import CurationError


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--lake", required=True, help="lake folder")
    p.add_argument("--manifest", help="the manifest whose labels just landed (its folder or manifest.parquet)")
    p.add_argument("--command", help="your own training command, with {train_manifest} {test_manifest} {output_dir}")
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--debug", action="store_true", help="re-raise errors with a traceback")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s", stream=sys.stderr)
    from curation.retrain import run_retrain

    try:
        s = run_retrain(args.lake, manifest=args.manifest, epochs=args.epochs, seed=args.seed, command=args.command)
    except CurationError as exc:
        if args.debug:
            raise
        print(f"retrain failed: {exc}", file=sys.stderr)
        return exc.exit_code
    except Exception as exc:  # noqa: BLE001 - the scheduler needs an exit code, not a traceback
        if args.debug:
            raise
        print(f"retrain failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(s.to_dict(), indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
