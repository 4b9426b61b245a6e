"""The state id kernel writes exactly ``f"{log_id}@{timestamp_us}"`` (trajectory_states.sql)."""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from curation.states import _kernels
from curation.states.build import _state_ids


def test_state_id_text_matches_python_formatting() -> None:
    rng = np.random.default_rng(1)
    ids = pa.array(["", "a", "veh-1", "ü-log", "x" * 300] * 40)
    rows = rng.integers(0, len(ids), 5000)
    edges = [0, 1, 9, 10, 11, 99, 100, 101, 999, 1000, 10**9, 10**18 - 1, 10**18, 2**63 - 1]
    gt = np.concatenate([np.array(edges), rng.integers(0, 2**62, rows.size - len(edges))]).astype(np.int64)
    got = _state_ids(pa.chunked_array([ids]), rows, gt).to_pylist()
    assert got == [f"{ids[int(r)].as_py()}@{int(g)}" for r, g in zip(rows, gt, strict=True)]
    # the kernel alone, on a sliced array (non-zero offsets)
    sliced = ids.slice(3)
    _, off_buf, data_buf = sliced.buffers()
    offsets = np.frombuffer(off_buf, dtype=np.int32)[sliced.offset: sliced.offset + len(sliced) + 1]
    out_off, out = _kernels.state_ids(offsets, np.frombuffer(data_buf, dtype=np.uint8), rows[:50] % len(sliced), gt[:50])
    text = pa.StringArray.from_buffers(50, pa.py_buffer(out_off.astype(np.int32)), pa.py_buffer(out)).to_pylist()
    assert text == [f"{sliced[int(r)].as_py()}@{int(g)}" for r, g in zip(rows[:50] % len(sliced), gt[:50], strict=True)]
