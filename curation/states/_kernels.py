"""numba kernels of the state builder: the linear passes over time-ordered rows (decision 0002).

They compute what ``sql/states/pose_buckets.sql``, ``pose_intervals.sql``, ``pose_grid.sql``
and ``trajectory_states.sql`` compute, to rounding (those files stay the readable reference;
``tests/states/test_engines.py`` keeps the two agreeing), but over rows that arrive grouped by
log and sorted by time, so every step is one pass without a hash table or a window sort.

Row inputs are the fixed-width columns of ``sql/states/pose_rows.sql`` (NULL spelled NaN) and
``rows``: the indices of the rows to use, in processing order — each (date, log) one contiguous
run with strictly increasing timestamps. All kernels release the GIL.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_opts = dict(nogil=True, cache=True, fastmath=False)

#: kinematics_source by the code ``keyframes`` returns
SOURCES = ("log", "mixed", "derived")
SOURCE_LOG, SOURCE_MIXED, SOURCE_DERIVED = 0, 1, 2


@nb.njit(**_opts)
def order_runs(h, ts, ok):  # pragma: no cover - compiled
    """Runs of the good rows in scan order: (log hash of each run, hashes of logs whose timestamps
    do not strictly increase within a run). h: (n,) uint64, ts: (n,) int64, ok: (n,) bool."""
    n = h.shape[0]
    run_h = np.empty(n, dtype=np.uint64)
    bad_h = np.empty(n, dtype=np.uint64)
    n_runs = 0
    n_bad = 0
    have = False
    prev_h = np.uint64(0)
    prev_ts = 0
    for i in range(n):
        if not ok[i]:
            continue
        if not have or h[i] != prev_h:
            run_h[n_runs] = h[i]
            n_runs += 1
        elif ts[i] <= prev_ts:
            bad_h[n_bad] = h[i]
            n_bad += 1
        have = True
        prev_h = h[i]
        prev_ts = ts[i]
    return run_h[:n_runs].copy(), bad_h[:n_bad].copy()


@nb.njit(**_opts)
def _bucket_starts(rows, h, day, frank, ts, step_us):  # pragma: no cover - compiled
    """Positions in ``rows`` where a bucket starts, and whether it also starts a (date, log) group."""
    m = rows.shape[0]
    starts = np.empty(m + 1, dtype=np.int64)
    new_group = np.empty(m, dtype=np.bool_)
    nb_ = 0
    end_ts = 0
    prev_h = np.uint64(0)
    prev_day = 0
    for k in range(m):
        r = rows[k]
        d = day[frank[r]]
        g = k == 0 or h[r] != prev_h or d != prev_day
        if g or ts[r] >= end_ts:
            starts[nb_] = k
            new_group[nb_] = g
            nb_ += 1
            end_ts = (ts[r] // step_us + 1) * step_us
        prev_h = h[r]
        prev_day = d
    starts[nb_] = m
    return starts[: nb_ + 1].copy(), new_group[:nb_].copy()


@nb.njit(**_opts)
def pose_buckets(rows, h, day, frank, ts, x, y, nbo, step_us, max_gap_us, jump_m,
                 max_speed_mps):  # pragma: no cover - compiled
    """One record per (date, log, b = ts // step) bucket, joined to the bucket before it in the
    same log: pose_buckets.sql + pose_intervals.sql.

    Returns (group_start, b, n, f_row, l_row, rss, vx, vy, n_bad_optional, pb, gap_us,
    inner_jump, prev_inner_jump, boundary_jump, interval_ok), one entry per bucket; f_row / l_row are
    row indices of the bucket's first and last sample; pb, gap_us are -1 and vx, vy NaN where
    undefined (no previous bucket; a single sample).
    """
    starts, group_start = _bucket_starts(rows, h, day, frank, ts, step_us)
    nb_ = group_start.shape[0]
    b = np.empty(nb_, dtype=np.int64)
    n = np.empty(nb_, dtype=np.int64)
    f_row = np.empty(nb_, dtype=np.int64)
    l_row = np.empty(nb_, dtype=np.int64)
    rss = np.empty(nb_, dtype=np.float64)
    vx = np.empty(nb_, dtype=np.float64)
    vy = np.empty(nb_, dtype=np.float64)
    nbad = np.empty(nb_, dtype=np.int64)
    pb = np.full(nb_, -1, dtype=np.int64)
    gap_us = np.full(nb_, -1, dtype=np.int64)
    inner = np.zeros(nb_, dtype=np.bool_)
    prev_inner = np.zeros(nb_, dtype=np.bool_)
    boundary = np.zeros(nb_, dtype=np.bool_)
    ok = np.zeros(nb_, dtype=np.bool_)
    rms_max = jump_m / 4.0
    for j in range(nb_):
        k0, k1 = starts[j], starts[j + 1]
        fr, lr = rows[k0], rows[k1 - 1]
        bj = ts[fr] // step_us
        t0 = bj * step_us
        x0, y0 = x[fr], y[fr]
        # sums for a least-squares line of position over time (t in s from the bucket start,
        # positions from the first sample)
        st = stt = sx = sy = sxt = syt = sxx = syy = 0.0
        bad = 0
        for k in range(k0, k1):
            r = rows[k]
            t = (ts[r] - t0) * 1e-6
            dx = x[r] - x0
            dy = y[r] - y0
            st += t
            stt += t * t
            sx += dx
            sy += dy
            sxt += dx * t
            syt += dy * t
            sxx += dx * dx
            syy += dy * dy
            bad += nbo[r]
        c = float(k1 - k0)
        c_tt = stt - st * st / c
        c_xt = sxt - sx * st / c
        c_yt = syt - sy * st / c
        c_xx = sxx - sx * sx / c
        c_yy = syy - sy * sy / c
        if c_tt > 1e-12:
            vx[j] = c_xt / c_tt
            vy[j] = c_yt / c_tt
            rss[j] = max(c_xx - c_xt * c_xt / c_tt, 0.0) + max(c_yy - c_yt * c_yt / c_tt, 0.0)
        else:
            vx[j] = np.nan
            vy[j] = np.nan
            rss[j] = 0.0
        b[j] = bj
        n[j] = k1 - k0
        f_row[j] = fr
        l_row[j] = lr
        nbad[j] = bad
        inner[j] = math.sqrt(rss[j] / c) > rms_max
        if group_start[j]:
            continue
        # the interval from the previous bucket's last sample to this bucket's first
        p = j - 1
        pr = l_row[p]
        pb[j] = b[p]
        gap_us[j] = ts[fr] - ts[pr]
        prev_inner[j] = inner[p]
        gs = gap_us[j] * 1e-6
        if not math.isnan(vx[p]) and not inner[p]:
            ex = x[fr] - x[pr] - vx[p] * gs
            ey = y[fr] - y[pr] - vy[p] * gs
            boundary[j] = math.sqrt(ex * ex + ey * ey) > jump_m + 5.0 * gs * gs
        else:
            ex = x[fr] - x[pr]
            ey = y[fr] - y[pr]
            boundary[j] = math.sqrt(ex * ex + ey * ey) > jump_m + max_speed_mps * gs
        ok[j] = gap_us[j] <= max_gap_us and not boundary[j]
    return group_start, b, n, f_row, l_row, rss, vx, vy, nbad, pb, gap_us, inner, prev_inner, boundary, ok


@nb.njit(inline="always", **_opts)
def _wrap_angle(a):  # pragma: no cover - compiled
    """a folded into [-pi, pi) (the ``wrap_angle`` macro of sql/macros.sql)."""
    return a - 2 * math.pi * math.floor((a + math.pi) / (2 * math.pi))


@nb.njit(inline="always", **_opts)
def _lerp(p, f, w):  # pragma: no cover - compiled
    return f if w == 1.0 else p + w * (f - p)


@nb.njit(**_opts)
def pose_grid(group_start, b, f_row, l_row, pb, prev_inner, interval_ok, ts, x, y, yaw, speed, accel,
              yaw_rate, step_us):  # pragma: no cover - compiled
    """The grid poses (pose_grid.sql): grid time m·step lies in bucket m and is interpolated between
    the previous bucket's last sample and the bucket's first; never across an unusable interval.

    Returns (group_start, m, f_row, brk, pose) with pose (n, 6): x, y, yaw, speed, accel, yaw_rate.
    """
    nbk = b.shape[0]
    total = 0
    for j in range(nbk):
        if interval_ok[j]:
            total += b[j] - pb[j]
        elif ts[f_row[j]] == b[j] * step_us:
            total += 1
    gstart = np.zeros(total, dtype=np.bool_)
    gm = np.empty(total, dtype=np.int64)
    gf = np.empty(total, dtype=np.int64)
    brk = np.zeros(total, dtype=np.int8)
    pose = np.empty((total, 6), dtype=np.float64)
    i = 0
    pending_start = False
    for j in range(nbk):
        if group_start[j]:
            pending_start = True
        fr = f_row[j]
        if interval_ok[j]:
            lo, hi = pb[j] + 1, b[j] + 1
        elif ts[fr] == b[j] * step_us:
            lo, hi = b[j], b[j] + 1
        else:
            continue
        pr = l_row[j - 1] if interval_ok[j] else fr
        for mm in range(lo, hi):
            gt = mm * step_us
            w = float(gt - ts[pr]) / float(ts[fr] - ts[pr]) if interval_ok[j] else 1.0
            gstart[i] = pending_start
            pending_start = False
            gm[i] = mm
            gf[i] = fr
            pose[i, 0] = _lerp(x[pr], x[fr], w)
            pose[i, 1] = _lerp(y[pr], y[fr], w)
            pose[i, 2] = yaw[fr] if w == 1.0 else yaw[pr] + w * _wrap_angle(yaw[fr] - yaw[pr])
            pose[i, 3] = _lerp(speed[pr], speed[fr], w)
            pose[i, 4] = _lerp(accel[pr], accel[fr], w)
            pose[i, 5] = _lerp(yaw_rate[pr], yaw_rate[fr], w)
            if not interval_ok[j] or (mm == pb[j] + 1 and prev_inner[j]):
                brk[i] = 1
            i += 1
    return gstart, gm, gf, brk, pose


@nb.njit(**_opts)
def keyframes(gstart, gm, brk, pose, step_us, n_fut, n_past):  # pragma: no cover - compiled
    """The trajectory-states (trajectory_states.sql): grid points with n_past points before and
    n_fut after them in the same log, consecutive, and no break on an edge in between.

    Returns (grid index, yaw, v, a, h, kinematics source, fut (n, 2·n_fut), past (n, 2·n_past)).
    """
    total = gm.shape[0]
    # edges that may not be spanned: a break, or the start of another log; cum[i] = number of them
    # among grid points 0 … i-1
    cum = np.zeros(total + 1, dtype=np.int64)
    for i in range(total):
        cum[i + 1] = cum[i] + (1 if gstart[i] or brk[i] != 0 else 0)
    keep = np.zeros(total, dtype=np.bool_)
    n_out = 0
    for i in range(n_past, total - n_fut):
        # grid times strictly increase within a log: n_fut + n_past steps between the ends of the
        # window mean consecutive grid points
        if cum[i + n_fut + 1] == cum[i - n_past + 1] and gm[i + n_fut] - gm[i - n_past] == n_fut + n_past:
            keep[i] = True
            n_out += 1
    idx = np.empty(n_out, dtype=np.int64)
    o_yaw = np.empty(n_out, dtype=np.float64)
    o_v = np.empty(n_out, dtype=np.float64)
    o_a = np.empty(n_out, dtype=np.float64)
    o_h = np.empty(n_out, dtype=np.float64)
    o_src = np.empty(n_out, dtype=np.int8)
    fut = np.empty((n_out, 2 * n_fut), dtype=np.float64)
    past = np.empty((n_out, 2 * n_past), dtype=np.float64)
    dt = step_us * 1e-6
    # heading of every grid point a keyframe or the point before one needs
    cos_g = np.empty(total, dtype=np.float64)
    sin_g = np.empty(total, dtype=np.float64)
    for i in range(total):
        if keep[i] or (i + 1 < total and keep[i + 1]):
            cos_g[i] = math.cos(pose[i, 2])
            sin_g[i] = math.sin(pose[i, 2])
    o = 0
    for i in range(total):
        if not keep[i]:
            continue
        gx, gy, gyaw = pose[i, 0], pose[i, 1], pose[i, 2]
        c, s = cos_g[i], sin_g[i]
        for k in range(1, n_fut + 1):
            dx, dy = pose[i + k, 0] - gx, pose[i + k, 1] - gy
            fut[o, 2 * k - 2] = c * dx + s * dy
            fut[o, 2 * k - 1] = c * dy - s * dx
        for k in range(n_past):
            dx, dy = pose[i - n_past + k, 0] - gx, pose[i - n_past + k, 1] - gy
            past[o, 2 * k] = c * dx + s * dy
            past[o, 2 * k + 1] = c * dy - s * dx
        # finite differences over the previous grid point (speed signed along the heading)
        xm1, ym1, yawm1 = pose[i - 1, 0], pose[i - 1, 1], pose[i - 1, 2]
        xm2, ym2 = pose[i - 2, 0], pose[i - 2, 1]
        v_fd = math.sqrt((gx - xm1) ** 2 + (gy - ym1) ** 2) / dt
        if (gx - xm1) * c + (gy - ym1) * s < 0:
            v_fd = -v_fd
        v_fd_m1 = math.sqrt((xm1 - xm2) ** 2 + (ym1 - ym2) ** 2) / dt
        if (xm1 - xm2) * cos_g[i - 1] + (ym1 - ym2) * sin_g[i - 1] < 0:
            v_fd_m1 = -v_fd_m1
        gs, ga, gh = pose[i, 3], pose[i, 4], pose[i, 5]
        idx[o] = i
        o_yaw[o] = math.atan2(s, c)
        o_v[o] = v_fd if math.isnan(gs) else gs
        o_a[o] = (v_fd - v_fd_m1) / dt if math.isnan(ga) else ga
        o_h[o] = _wrap_angle(gyaw - yawm1) / dt if math.isnan(gh) else gh
        n_nan = int(math.isnan(gs)) + int(math.isnan(ga)) + int(math.isnan(gh))
        o_src[o] = SOURCE_LOG if n_nan == 0 else (SOURCE_DERIVED if n_nan == 3 else SOURCE_MIXED)
        o += 1
    return idx, o_yaw, o_v, o_a, o_h, o_src, fut, past


#: "00" "01" … "99": two decimal digits per division in ``state_ids``
_DIGITS2 = np.frombuffer("".join(f"{i:02d}" for i in range(100)).encode(), dtype=np.uint8).copy()


@nb.njit(error_model="numpy", **_opts)
def state_ids(offsets, data, rows, gt):  # pragma: no cover - compiled
    """UTF-8 buffers of ``log_id || '@' || gt`` (trajectory_states.sql): the log ids of ``rows`` in a
    string array given by its (offsets, data) buffers, and the keyframe times gt (int64 ≥ 0).

    Returns (offsets (n + 1,) int64, data (…,) uint8)."""
    n = rows.shape[0]
    out_off = np.empty(n + 1, dtype=np.int64)
    n_digits = np.empty(n, dtype=np.int64)
    total = 0
    for i in range(n):
        r = rows[i]
        v = np.uint64(gt[i])
        nd = 1
        p10 = np.uint64(10)
        while nd < 20 and v >= p10:  # 20 digits: the largest uint64
            nd += 1
            p10 = p10 * np.uint64(10)
        n_digits[i] = nd
        total += offsets[r + 1] - offsets[r] + 1 + nd
    out = np.empty(total, dtype=np.uint8)
    p = 0
    for i in range(n):
        out_off[i] = p
        a = offsets[rows[i]]
        m = offsets[rows[i] + 1] - a
        out[p:p + m] = data[a:a + m]
        p += m
        out[p] = 64  # '@'
        v = np.uint64(gt[i])
        e = p + n_digits[i]  # the last digit
        while v >= np.uint64(100):
            q = v // np.uint64(100)
            d = np.int64(v - q * np.uint64(100))
            out[e] = _DIGITS2[2 * d + 1]
            out[e - 1] = _DIGITS2[2 * d]
            e -= 2
            v = q
        if v >= np.uint64(10):
            d = np.int64(v)
            out[e] = _DIGITS2[2 * d + 1]
            out[e - 1] = _DIGITS2[2 * d]
        else:
            out[e] = 48 + np.int64(v)
        p += n_digits[i] + 1
    out_off[n] = p
    return out_off, out
