"""The dates holding a night's logs, found from the log ids as the files hold them (dictionary-encoded)."""
from __future__ import annotations

import datetime as dt

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from curation.states import _dates_of_logs


def test_dates_of_logs_equal_the_plain_search_over_dictionary_and_plain_chunks() -> None:
    rng = np.random.default_rng(0)
    names = [f"veh{i:04d}-2024-01-{d:02d}-000" for i in range(30) for d in range(1, 6)]
    chunks, days = [], []
    for k in range(6):
        n = 500
        ids = pa.array([names[i] if i % 17 else None for i in rng.integers(0, len(names), n)], pa.string())
        chunks.append(pc.dictionary_encode(ids) if k % 2 else ids.dictionary_encode().cast(pa.string()))
        days.append(pa.array([dt.date(2024, 1, 1 + k)] * n, pa.date32()))
    # one column of dictionary chunks, one of plain chunks (a file written without a dictionary)
    for col in (pa.chunked_array([c if pa.types.is_dictionary(c.type) else pc.dictionary_encode(c) for c in chunks]),
                pa.chunked_array([c.cast(pa.string()) if pa.types.is_dictionary(c.type) else c for c in chunks])):
        seen = pa.table({"log_id": col, "date": pa.chunked_array(days)})
        logs = pa.array(names[:7] + ["not-a-log"], pa.string())
        plain = seen.column("log_id").cast(pa.string()) if pa.types.is_dictionary(col.type) else seen.column("log_id")
        want = pc.unique(seen.column("date").filter(pc.is_in(plain, value_set=logs)).combine_chunks())
        got = _dates_of_logs(seen, logs)
        assert sorted(got.to_pylist()) == sorted(want.to_pylist()) and len(want) > 0
    assert len(_dates_of_logs(seen, pa.array(["not-a-log"], pa.string()))) == 0
