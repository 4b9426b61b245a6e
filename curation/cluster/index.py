"""The summary's nearest-centroid index: a k-d tree over the micro-clusters' centroids.

A night searches the summary's centroids twice: the night's states for the micro-cluster to join
(:func:`~curation.cluster.summary.nearest_within`, over the summary as loaded) and the new
micro-clusters for their nearest neighbours (typicality, over the summary after the night). Each
search needs a k-d tree over every centroid, and building one is linear in the summary (6–7 s at
2.6M micro-clusters on one core), so a night builds one tree, not two:

- the tree over the summary after the night is built in a background thread while the linkage
  runs (scipy builds it without the GIL), used for typicality, and written to the lake next to the
  summary (:func:`save_index`);
- the next night loads it (:func:`load_index`) instead of building the tree over the summary it
  loads, which is that same summary. The file says which summary it indexes (a SHA-256 of the
  micro-clusters' sums and counts) and is used only when the loaded summary has that digest, so a
  summary changed in between (a rebuild, a coarsening, another writer) gets a fresh tree, never a
  stale one. The file is a cache: any failure to read or write it costs a build, nothing else.

The tree is scipy's ``cKDTree`` over the centroids in their principal axes (:class:`CentroidIndex`);
the file holds its own state arrays in `.npy` format, one after another (no pickle, no archive), and
the scipy version that wrote them. The points are written in the tree's leaf order, so a local
lake's next night memory-maps the file as it lies (read-only: the page cache's pages, no copy).
"""
from __future__ import annotations

import hashlib
import json
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Generic, TypeVar

import numpy as np
import scipy
from scipy.spatial import cKDTree

from . import kernels as K

if TYPE_CHECKING:
    from curation.lake import Lake

log = logging.getLogger("curation.cluster.index")

#: rows of the centroids the principal axes are estimated from, at most (an even stride)
AXES_SAMPLE = 200_000
_CHUNK = 262_144
#: where the index of the current summary lies, under the lake root
INDEX_DIR = "index/micro_clusters"
_FORMAT = 3


@dataclass
class Centroids:
    """A summary's centroids, computed for the rows asked for (``linear / weight``, as
    :meth:`Summary.centroids`): searches over the summary hold no (M, 27) copy of them."""

    linear: np.ndarray   # (M, 27)
    weight: np.ndarray   # (M,)

    @classmethod
    def of(cls, x: Any) -> Centroids:
        """Of a :class:`~curation.cluster.summary.Summary` (its sums) or of an (M, 27) array."""
        if hasattr(x, "linear") and hasattr(x, "weight"):
            return cls(x.linear, x.weight)
        x = np.asarray(x, np.float64)
        return cls(x, np.ones(len(x)))

    def __len__(self) -> int:
        return len(self.weight)

    def rows(self, idx: np.ndarray | slice) -> np.ndarray:
        return np.asarray(self.linear[idx] / np.maximum(self.weight[idx], 1e-300)[:, None], np.float64)


@dataclass
class CentroidIndex:
    """A k-d tree over centroids in their principal axes. The rotation keeps every L2 distance (to
    rounding), so a query finds the neighbours the plain tree finds; but the tree's axis-aligned
    splits then follow the data (a future path's 24 coordinates are strongly correlated), which
    makes k-NN queries on the summary 2–3× faster (``docs/benchmarks/streaming.md``)."""

    tree: cKDTree
    mean: np.ndarray   # (27,)
    axes: np.ndarray   # (27, 27) orthonormal columns, by decreasing variance
    #: (M,) the centroid (row of the summary) at each of the tree's points: the points lie in the
    #: tree's leaf order (:func:`in_leaf_order`); None when they lie in the summary's order
    rows: np.ndarray | None = None

    def rotate(self, x: np.ndarray) -> np.ndarray:
        return np.asarray((np.asarray(x, np.float64) - self.mean) @ self.axes)

    def query(self, x: np.ndarray, *, ordered: bool = False, **kwargs: Any) -> tuple[np.ndarray, np.ndarray]:
        """``cKDTree.query`` of the rows of x (original axes), answers in the order of the rows. The
        rows are searched in :meth:`order` unless ``ordered`` says the caller ordered them already:
        a row's answer does not depend on the order, but nearby rows search the same nodes, and
        searching them one after another keeps those in cache (2–2.5× faster on the 2.6M summary)."""
        r = self.rotate(x)
        if ordered or len(r) < 2:
            d, idx = self.tree.query(r, **kwargs)
            return np.asarray(d), self._summary_rows(np.asarray(idx))
        order = spatial_order(r, self.cell())
        d, idx = (np.asarray(a) for a in self.tree.query(r[order], **kwargs))
        d_out, idx_out = np.empty_like(d), np.empty_like(idx)
        d_out[order], idx_out[order] = d, self._summary_rows(idx)
        return d_out, idx_out

    def _summary_rows(self, idx: np.ndarray) -> np.ndarray:
        """The tree's answers (point positions; M where a bounded query found none) as rows of
        the summary (M kept)."""
        if self.rows is None:
            return idx
        m = len(self.rows)
        return np.where(idx < m, self.rows[np.minimum(idx, m - 1)], idx)

    def points(self, rows: np.ndarray) -> np.ndarray:
        """The tree's points (rotated centroids) of these rows of the summary."""
        data = np.asarray(self.tree.data)
        if self.rows is None:
            return data[rows]
        at = np.empty(len(self.rows), np.int64)
        at[self.rows] = np.arange(len(self.rows))
        return data[at[rows]]

    def order(self, x: np.ndarray) -> np.ndarray:
        """The order to search the rows of x (original axes) in: :func:`spatial_order`."""
        return spatial_order(self.rotate(x), self.cell())

    def cell(self) -> float:
        """The grid cell of :func:`spatial_order`: 1 / :data:`ORDER_CELLS` of the spread of the
        indexed centroids along the last of the :data:`ORDER_AXES` principal axes (a sample's)."""
        data = self.tree.data
        k = min(ORDER_AXES, data.shape[1]) if data.ndim == 2 else 0
        if not len(data) or not k:
            return 1.0
        step = float(data[:: max(1, len(data) // 20_000), k - 1].std()) / ORDER_CELLS
        return step if np.isfinite(step) and step > 0 else 1.0


#: principal axes the search order is taken over, and the grid's cells per spread of the last one
ORDER_AXES = 3
ORDER_CELLS = 8.0


def spatial_order(r: np.ndarray, cell: float) -> np.ndarray:
    """A permutation of the rows of ``r`` (points in principal axes) that visits them cell by cell
    of a grid of side ``cell`` over the first :data:`ORDER_AXES` axes, lexicographically."""
    k = min(ORDER_AXES, r.shape[1])
    cells = np.floor(r[:, :k] / cell)
    return np.lexsort(cells[:, ::-1].T)


def centroid_index(C: Any, leaf_order: bool = True, order: np.ndarray | None = None) -> CentroidIndex:
    """:class:`CentroidIndex` over the centroids (rows of an array, or a summary's, or
    :class:`Centroids`). Its tree splits at the sliding midpoint rather than the median: as fast to
    build, and in the principal axes both the radius-bounded and the k-NN queries of the summary
    are faster on it. The rotated copy is the index's only (M, 27) array. ``order`` (a permutation
    of the rows) is the order its points lie in memory (default: the rows' own); the tree, its
    rotation and every answer are those of the default, but a tree whose points lie near its leaf
    order — such as the previous night's leaf order with the new rows after it — searches about
    twice as fast. With ``leaf_order`` (the default) the points are then moved into the tree's
    exact leaf order (:func:`in_leaf_order`)."""
    cen = C if isinstance(C, Centroids) else Centroids.of(C)
    m, dim = cen.linear.shape
    if order is not None:
        order = np.asarray(order, np.int64)
        if order.shape != (m,):
            raise ValueError(f"order: {order.shape} for {m} centroids")
    # the centroids are computed once, into the array that then holds them rotated, chunk by chunk;
    # their mean is summed in the rows' own order whatever ``order`` is (the same rotation): with an
    # order, through one chunk's scratch
    rotated = np.empty((m, dim))
    total = np.zeros(dim)
    scratch = np.empty((min(m, _CHUNK), dim)) if order is not None else rotated
    for a in range(0, m, _CHUNK):
        b = min(a + _CHUNK, m)
        into = rotated[a:b] if order is None else scratch[: b - a]
        np.divide(cen.linear[a:b], np.maximum(cen.weight[a:b], 1e-300)[:, None], out=into)
        total += into.sum(axis=0)
        if order is not None:
            K.centroids_in_order_nb(cen.linear, np.asarray(cen.weight, np.float64), order, a, rotated[a:b])
    del scratch
    mean = total / max(m, 1)
    axes = np.eye(dim)
    if m > dim:
        sample = cen.rows(slice(None, None, max(1, m // AXES_SAMPLE))) - mean
        w, v = np.linalg.eigh(sample.T @ sample)
        if np.isfinite(v).all():
            axes = v[:, ::-1]
    for a in range(0, m, _CHUNK):
        np.matmul(rotated[a:a + _CHUNK] - mean, axes, out=rotated[a:a + _CHUNK])
    index = CentroidIndex(cKDTree(rotated, balanced_tree=False), mean, axes, order)
    return in_leaf_order(index) if leaf_order else index


def in_leaf_order(index: CentroidIndex) -> CentroidIndex:
    """Put the index's points, in place, into its tree's leaf order (the order of its
    ``indices``), keeping the summary's row of each point in ``rows``; returns ``index``. A
    leaf's points are then one run of memory rather than scattered over the summary's order, and
    the summary's searches run about twice as fast (on the 2.6M-centroid tree: 0.9 → 0.45 s for
    300k radius-bounded queries, 5.3–6.5 → 2.6–3.0 s for k = 21). The same nodes, splits and
    points: every query answers as before, distances bit for bit (``tests/cluster/test_index.py``).
    Moving 2.6M points takes about a second; an index :func:`save_index` wrote (and the night's
    tree built with ``leaf_order``) lies in leaf order already and is returned as it is. Points
    memory-mapped read-only are copied first. Nothing may search the index meanwhile."""
    tree = index.tree
    if tree.n == 0:
        return index
    # (the tree's state is taken only when the points move: it copies the tree's nodes)
    if index.rows is not None and bool(K.is_identity_nb(np.asarray(tree.indices, np.int64))):
        return index
    st = tree.__getstate__()
    order = np.asarray(st[7], np.int64)
    data = st[1]
    if not (isinstance(data, np.ndarray) and data.flags.c_contiguous and data.flags.writeable):
        data = np.array(data, np.float64, order="C")
    K.gather_rows_inplace_nb(data, order)
    moved = cKDTree.__new__(cKDTree)
    moved.__setstate__((st[0], data, st[2], st[3], st[4], st[5], st[6], np.arange(tree.n, dtype=np.intp),
                        None, None))
    index.tree, index.rows = moved, order if index.rows is None else np.asarray(index.rows, np.int64)[order]
    return index


def summary_digest(linear: np.ndarray, weight: np.ndarray) -> str:
    """SHA-256 of a summary's sums and counts as ``micro_clusters`` stores them (counts as int64):
    equal digests, equal centroids, the same tree."""
    h = hashlib.sha256()
    h.update(np.asarray(linear.shape, np.int64).tobytes())
    h.update(memoryview(np.ascontiguousarray(linear, np.float64)).cast("B"))
    h.update(memoryview(np.rint(weight).astype(np.int64)).cast("B"))
    return h.hexdigest()


def indexes(index: CentroidIndex, C: Any, sample: int = 256) -> bool:
    """Whether ``index`` holds the centroids of ``C`` (a summary, :class:`Centroids` or an array):
    as many, and ``sample`` of them, evenly spread, where the index has them (to rounding). A check
    against pairing a saved index with the wrong summary where no digest of the sums was taken."""
    cen = C if isinstance(C, Centroids) else Centroids.of(C)
    m = len(cen)
    if int(index.tree.n) != m:
        return False
    if m == 0:
        return True
    rows = np.unique(np.linspace(0, m - 1, min(sample, m)).astype(np.int64))
    want = index.rotate(cen.rows(rows))
    got = index.points(rows)
    return bool(np.allclose(got, want, rtol=1e-9, atol=1e-9))


T = TypeVar("T")


class Background(Generic[T]):
    """``fn()`` in a thread started now; :meth:`result` waits for it (and raises what it raised)."""

    def __init__(self, fn: Callable[[], T], name: str) -> None:
        self._out: list[T] = []
        self._err: list[BaseException] = []

        def run() -> None:
            try:
                self._out.append(fn())
            except BaseException as exc:  # noqa: BLE001 — re-raised in the caller's thread by result()
                self._err.append(exc)

        self._thread = threading.Thread(target=run, name=name, daemon=True)
        self._thread.start()

    def result(self) -> T:
        self._thread.join()
        if self._err:
            raise self._err[0]
        return self._out[0]


def build_in_background(linear: np.ndarray, weight: np.ndarray, leaf_order: bool = False,
                        order: np.ndarray | None = None) -> Background[CentroidIndex]:
    """Start building the index over these centroids (the arrays must not change meanwhile), its
    points in memory in ``order`` (:func:`centroid_index`; default the rows' own), and in the
    tree's leaf order after with ``leaf_order``."""
    return Background(lambda: centroid_index(Centroids(linear, weight), leaf_order, order), "centroid-index")


# ---- on disk ------------------------------------------------------------------------------------
#: the cKDTree state arrays the file keeps (its state but the periodic box, which is never used)
_STATE = ("tree", "data", "n", "m", "leafsize", "maxes", "mins", "indices")
#: the arrays of the file, in their order: the metadata first
#: (``rows``: the summary's row of each of the tree's points; empty: the points lie in the summary's order)
_ARRAYS = ("meta", *(f"s_{k}" for k in _STATE), "mean", "axes", "rows")
#: the arrays after the metadata, by the formats read (2: no ``rows``, the points in the summary's order)
_READS = {_FORMAT: _ARRAYS[1:], 2: _ARRAYS[1:-1]}
_SUFFIX = ".npy-seq"


def _state_arrays(index: CentroidIndex) -> dict[str, np.ndarray]:
    st = list(index.tree.__getstate__())
    if len(st) != len(_STATE) + 2 or st[8] is not None or st[9] is not None:   # + boxsize, boxsize_data
        raise ValueError("unexpected cKDTree state layout")
    out = {f"s_{k}": np.asarray(v) for k, v in zip(_STATE, st[:8], strict=True)}
    rows = np.zeros(0, np.int64) if index.rows is None else np.asarray(index.rows, np.int64)
    return out | {"mean": index.mean, "axes": index.axes, "rows": rows}


def save_index(lake: Lake, index: CentroidIndex, digest: str) -> None:
    """Write ``index`` (over the summary of ``digest``) as the lake's current index, replacing the
    previous one: its points in the tree's leaf order, with the summary's row of each (the loader
    maps them as they lie). Written under a temporary name
    and moved into place. The file is the arrays of :data:`_ARRAYS` one after another, each in
    numpy's ``.npy`` format (no archive to checksum: written and read at the speed of the disk)."""
    fs, folder = lake.fs, str(lake.path(*INDEX_DIR.split("/")))
    meta = {"format": _FORMAT, "digest": digest, "scipy": scipy.__version__, "m": int(index.tree.n)}
    arrays = _state_arrays(index) | {"meta": np.array(json.dumps(meta))}
    # the points are written in the tree's leaf order (the order of its ``indices``, which become
    # the identity; the summary's row of each point goes with it), so the next night maps the file
    # as it lies and searches it at full speed, moving nothing
    perm = np.asarray(arrays["s_indices"], np.int64)
    moved = len(perm) > 0 and not bool(K.is_identity_nb(perm))
    if moved:
        rows = arrays["rows"]
        arrays["rows"] = perm.copy() if rows.size == 0 else np.asarray(rows, np.int64)[perm]
        arrays["s_indices"] = np.arange(len(perm), dtype=arrays["s_indices"].dtype)
    fs.makedirs(folder, exist_ok=True)
    final, tmp = f"{folder}/{digest[:16]}{_SUFFIX}", f"{folder}/{digest[:16]}{_SUFFIX}.tmp"
    with fs.open(tmp, "wb") as f:
        for name in _ARRAYS:
            if moved and name == "s_data":
                _write_rows_in_order(f, np.asarray(arrays[name]), perm)
            else:
                np.lib.format.write_array(f, np.asarray(arrays[name]), allow_pickle=False)
    fs.mv(tmp, final)
    for p in fs.ls(folder, detail=False):
        if str(p).rstrip("/").split("/")[-1] != final.split("/")[-1]:
            fs.rm(p)


def _write_rows_in_order(f: Any, data: np.ndarray, order: np.ndarray) -> None:
    """Write ``data[order]`` (rows of a C-ordered 2-D array) to ``f`` as one ``.npy`` array, a
    chunk of rows at a time (no copy of the whole)."""
    header = {"descr": np.lib.format.dtype_to_descr(data.dtype), "fortran_order": False, "shape": data.shape}
    np.lib.format.write_array_header_2_0(f, header) if len(repr(header)) > 60_000 \
        else np.lib.format.write_array_header_1_0(f, header)
    buf = np.empty((min(_CHUNK, len(order)), *data.shape[1:]), data.dtype)
    for a in range(0, len(order), _CHUNK):
        part = buf[: min(_CHUNK, len(order) - a)]
        np.take(data, order[a:a + len(part)], axis=0, out=part)
        f.write(memoryview(part).cast("B"))


def _mapped_array(f: Any, path: str) -> np.ndarray:
    """The next ``.npy`` array of the open file ``f`` (at ``path``), memory-mapped read-only; ``f``
    is left after it."""
    version = np.lib.format.read_magic(f)
    if version not in ((1, 0), (2, 0)):
        raise ValueError(f"an .npy array of version {version}")
    read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
    shape, fortran, dtype = read_header(f)
    if dtype.hasobject:
        raise ValueError("an object array in the index")
    start = f.tell()
    size = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    f.seek(start + size)
    if size == 0:
        return np.zeros(shape, dtype)
    return np.memmap(path, dtype=dtype, mode="r", offset=start, shape=shape, order="F" if fortran else "C")


def load_index(lake: Lake, digest: str, leaf_order: bool = True) -> CentroidIndex | None:
    """The lake's saved index if it indexes the summary of ``digest`` (and this scipy reads it),
    else None. On a local lake its arrays are memory-mapped, read-only. With ``leaf_order``, points
    that do not lie in leaf order (a file of an earlier writer) are put in it, in memory
    (:func:`in_leaf_order`); those :func:`save_index` wrote already do."""
    fs, folder = lake.fs, str(lake.path(*INDEX_DIR.split("/")))
    path = f"{folder}/{digest[:16]}{_SUFFIX}"
    try:
        if not fs.exists(path):
            return None
        # a local lake: the arrays are memory-mapped, read-only (no copy; the pages the previous
        # night wrote are still in the page cache); else read through fsspec
        with open(path, "rb") if lake.local else fs.open(path, "rb") as f:
            meta = json.loads(str(np.lib.format.read_array(f, allow_pickle=False)))
            if meta.get("format") not in _READS or (meta.get("digest"), meta.get("scipy")) != (digest, scipy.__version__):
                return None
            z = {name: _mapped_array(f, path) if lake.local else np.lib.format.read_array(f, allow_pickle=False)
                 for name in _READS[meta["format"]]}
            if f.read(1):
                raise ValueError("data after the index's arrays")
        tree = cKDTree.__new__(cKDTree)
        st = [z[f"s_{k}"] for k in _STATE]
        tree.__setstate__((st[0], st[1], int(st[2]), int(st[3]), int(st[4]), st[5], st[6], st[7], None, None))
        rows = z.get("rows", np.zeros(0, np.int64))
        if len(rows) not in (0, tree.n):
            raise ValueError("the index's rows do not match its points")
        index = CentroidIndex(tree, z["mean"], z["axes"], np.asarray(rows, np.int64) if len(rows) else None)
        return in_leaf_order(index) if leaf_order else index
    except Exception as exc:  # noqa: BLE001 — a cache: an unreadable file means a build, logged
        log.warning("the saved centroid index at %s could not be read (%s): building it", path, exc)
        return None
