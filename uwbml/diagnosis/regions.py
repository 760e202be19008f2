"""Region scans of the ``offset@region`` hypothesis: the best axis-aligned box or ellipse of the tag's
(x, y) inside which a constant offset lowers the squared error most.

Pure numpy on coordinate arrays and a residual (no design object): :func:`box_scan` (summed-area
tables on a quantile grid) and :func:`refine_box` (each edge moved to the best split between the
rows' own coordinates); :func:`ellipse_scan` (a histogram grid of candidate centres and half-axes)
and :func:`refine_ellipse` (a soft-edged least-squares polish).  :func:`uwbml.diagnosis.hypotheses.fit_region`
runs them for the pooled rows and for each anchor.
"""

from __future__ import annotations

import numpy as np

__all__ = ["box_scan", "ellipse_scan", "in_ellipse", "inside_box", "refine_box", "refine_ellipse", "two_mean_gain",
           "ELLIPSE_AXES", "ELLIPSE_CENTRES", "ELLIPSE_GRID", "ELLIPSE_REFINE_EVALS", "ELLIPSE_REFINE_ROWS",
           "ELLIPSE_SOFT_EDGE", "REGION_BINS", "REGION_MIN_ROWS"]

#: quantile bins per axis of the coarse box scan of a region, and the least rows inside / outside
REGION_BINS, REGION_MIN_ROWS = 20, 20
#: ellipse scan: histogram cells per axis, candidate centres and half-axes per axis, refinement rounds
ELLIPSE_GRID, ELLIPSE_CENTRES, ELLIPSE_AXES = 24, 12, 6
#: refinement: logistic edge width (normalised radius), most residual evaluations, most rows
ELLIPSE_SOFT_EDGE, ELLIPSE_REFINE_EVALS, ELLIPSE_REFINE_ROWS = 0.05, 60, 20000


def box_scan(x, y, r, rows, edges_x, edges_y):
    """Best box (bin indices) of one row subset on a quantile grid: summed-area tables of the
    residual's sum and count, every box scored by the two-mean gain at once."""
    gx = np.clip(np.searchsorted(edges_x, x[rows], side="right") - 1, 0, len(edges_x) - 2)
    gy = np.clip(np.searchsorted(edges_y, y[rows], side="right") - 1, 0, len(edges_y) - 2)
    nx, ny = len(edges_x) - 1, len(edges_y) - 1
    cnt = np.zeros((nx + 1, ny + 1))
    sm = np.zeros((nx + 1, ny + 1))
    np.add.at(cnt, (gx + 1, gy + 1), 1.0)
    np.add.at(sm, (gx + 1, gy + 1), r[rows])
    C, S = cnt.cumsum(0).cumsum(1), sm.cumsum(0).cumsum(1)
    i0, i1 = np.triu_indices(nx + 1, 1)
    j0, j1 = np.triu_indices(ny + 1, 1)

    def box(T):
        return (T[i1][:, j1] - T[i0][:, j1] - T[i1][:, j0] + T[i0][:, j0])

    n_in, s_in = box(C), box(S)
    N, T = float(rows.size), float(r[rows].sum())
    n_out, s_out = N - n_in, T - s_in
    with np.errstate(invalid="ignore", divide="ignore"):
        gain = np.where((n_in >= REGION_MIN_ROWS) & (n_out >= REGION_MIN_ROWS), s_in**2 / n_in + s_out**2 / n_out, -np.inf)
    k = int(np.argmax(gain))
    a, b = np.unravel_index(k, gain.shape)
    return float(gain[a, b]), [float(edges_x[i0[a]]), float(edges_x[i1[a]]), float(edges_y[j0[b]]), float(edges_y[j1[b]])]


def inside_box(x, y, box) -> np.ndarray:
    """Rows inside ``box = [x0, x1, y0, y1]`` (``x0 <= x < x1``; the effect's region-cell rule)."""
    with np.errstate(invalid="ignore"):
        return (x >= box[0]) & (x < box[1]) & (y >= box[2]) & (y < box[3])


def refine_box(x, y, r, rows, box, passes: int = 2):
    """Move each edge of ``box`` to the best split between the rows' own coordinates (exact)."""
    box = list(box)
    xr, yr, rr = x[rows], y[rows], r[rows]
    N, T = float(rows.size), float(rr.sum())
    for _ in range(passes):
        for e in range(4):
            axis_v, other_v = (xr, yr) if e < 2 else (yr, xr)
            lo_o, hi_o = (box[2], box[3]) if e < 2 else (box[0], box[1])
            band = (other_v >= lo_o) & (other_v < hi_o)  # rows the edge can move in or out
            v, w = axis_v[band], rr[band]
            if v.size < 2:
                continue
            order = np.argsort(v)
            v, w = v[order], w[order]
            cand = np.concatenate([v, [v[-1] + 1e-9]])
            lo_b, hi_b = (box[0], box[1]) if e < 2 else (box[2], box[3])
            if e % 2 == 0:  # lower edge at c: inside = c <= v < hi
                c_in = np.searchsorted(v, cand, side="left")
                hi_i = np.searchsorted(v, hi_b, side="left")
                n_in = np.maximum(hi_i - c_in, 0).astype(float)
                cs = np.concatenate([[0.0], np.cumsum(w)])
                s_in = np.where(hi_i > c_in, cs[hi_i] - cs[np.minimum(c_in, hi_i)], 0.0)
                ok = cand < hi_b
            else:  # upper edge at c: inside = lo <= v < c
                lo_i = np.searchsorted(v, lo_b, side="left")
                c_in = np.searchsorted(v, cand, side="left")
                n_in = np.maximum(c_in - lo_i, 0).astype(float)
                cs = np.concatenate([[0.0], np.cumsum(w)])
                s_in = np.where(c_in > lo_i, cs[c_in] - cs[np.minimum(lo_i, c_in)], 0.0)
                ok = cand > lo_b
            n_out, s_out = N - n_in, T - s_in
            with np.errstate(invalid="ignore", divide="ignore"):
                g = np.where(ok & (n_in >= REGION_MIN_ROWS) & (n_out >= REGION_MIN_ROWS),
                             s_in**2 / n_in + s_out**2 / n_out, -np.inf)
            if np.isfinite(g).any():
                box[e] = float(cand[int(np.argmax(g))])
    return box


def two_mean_gain(n_in, s_in, N, T):
    n_out, s_out = N - n_in, T - s_in
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where((n_in >= REGION_MIN_ROWS) & (n_out >= REGION_MIN_ROWS), s_in**2 / n_in + s_out**2 / n_out, -np.inf)


def in_ellipse(x, y, e) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return ((x - e[0]) / e[2]) ** 2 + ((y - e[1]) / e[3]) ** 2 <= 1.0


def ellipse_scan(x, y, r, rows):
    """Best axis-aligned ellipse of one row subset: a grid of centres and half-axes scored on a
    :data:`ELLIPSE_GRID`-cell histogram of the residual (all candidates at once), then refined
    on the rows themselves (least squares with a soft edge)."""
    xr, yr, rr = x[rows], y[rows], r[rows]
    lo, hi = np.array([xr.min(), yr.min()]), np.array([xr.max(), yr.max()])
    ext = np.maximum(hi - lo, 1e-6)
    G = ELLIPSE_GRID
    cnt, ex, ey = np.histogram2d(xr, yr, bins=G, range=[[lo[0], hi[0]], [lo[1], hi[1]]])
    sm, _, _ = np.histogram2d(xr, yr, bins=[ex, ey], weights=rr)
    cen = np.linspace(0.05, 0.95, ELLIPSE_CENTRES)
    axes = np.geomspace(0.06, 0.6, ELLIPSE_AXES)
    # separable: ((x - cx) / ax)^2 per (cx, ax, x cell) plus the same in y, <= 1 inside
    ux = ((0.5 * (ex[:-1] + ex[1:]))[None, None, :] - (lo[0] + cen * ext[0])[:, None, None]) / (axes * ext[0])[None, :, None]
    uy = ((0.5 * (ey[:-1] + ey[1:]))[None, None, :] - (lo[1] + cen * ext[1])[:, None, None]) / (axes * ext[1])[None, :, None]
    ux = (ux**2).reshape(-1, G).astype(np.float32)  # (centre x half-axis, cell)
    uy = (uy**2).reshape(-1, G).astype(np.float32)
    inside = ((ux[:, None, :, None] + uy[None, :, None, :]) <= 1.0).astype(np.float32)  # (cand x, cand y, cells)
    both = np.tensordot(inside, np.stack([cnt, sm], axis=-1).astype(np.float32), axes=([2, 3], [0, 1]))
    n_in, s_in = both[..., 0].astype(float), both[..., 1].astype(float)
    N, T = float(rows.size), float(rr.sum())
    gain = two_mean_gain(n_in, s_in, N, T)
    a, b = np.unravel_index(int(np.argmax(gain)), gain.shape)
    (icx, iax), (icy, iay) = np.unravel_index(a, (ELLIPSE_CENTRES, ELLIPSE_AXES)), np.unravel_index(b, (
        ELLIPSE_CENTRES, ELLIPSE_AXES))
    e = np.array([lo[0] + cen[icx] * ext[0], lo[1] + cen[icy] * ext[1], axes[iax] * ext[0], axes[iay] * ext[1]])

    m = in_ellipse(xr, yr, e)
    return float(two_mean_gain(np.array(float(m.sum())), np.array(float(rr[m].sum())), N, T)), e


def refine_ellipse(x, y, r, rows, e):
    """Refine an ellipse on the rows: least squares of a two-level model whose membership is a
    soft ellipse (a logistic edge :data:`ELLIPSE_SOFT_EDGE` wide in normalised radius), hardened
    again at the end; returns (gain, ellipse)."""
    from scipy.optimize import least_squares

    if rows.size > ELLIPSE_REFINE_ROWS:  # an even stride through the rows: the shape, not every row
        rows = rows[:: int(np.ceil(rows.size / ELLIPSE_REFINE_ROWS))]
    xr, yr, rr = x[rows], y[rows], r[rows]
    ext = np.maximum(np.array([np.ptp(xr), np.ptp(yr)]), 1e-6)
    N, T = float(rows.size), float(rr.sum())

    def exact(ev):
        m = in_ellipse(xr, yr, ev)
        return float(two_mean_gain(np.array(float(m.sum())), np.array(float(rr[m].sum())), N, T))

    best = exact(e)
    m0 = in_ellipse(xr, yr, e)
    m_in = float(rr[m0].mean()) if m0.any() else 0.0
    m_out = float(rr[~m0].mean()) if (~m0).any() else 0.0

    def parts(th):  # half-axes as logarithms: positive without bounds (MINPACK's Levenberg-Marquardt)
        lg = np.clip(th[2:4], lo_log, hi_log)  # clipped: the search may try absurd axes
        ux, uy = (xr - th[0]) / np.exp(lg[0]), (yr - th[1]) / np.exp(lg[1])
        q = ux**2 + uy**2
        t = np.tanh((1.0 - np.minimum(q, 50.0)) / (2.0 * ELLIPSE_SOFT_EDGE))
        return lg, ux, uy, q, t, 0.5 * (1.0 + t)

    def resid(th):
        *_, member = parts(th)
        return rr - (th[5] + (th[4] - th[5]) * member)

    def jac(th):  # analytic: three times fewer residual evaluations than finite differences
        lg, ux, uy, q, t, member = parts(th)
        ax, ay = np.exp(lg)
        dm_dq = np.where(q < 50.0, -(1.0 - t**2) / (4.0 * ELLIPSE_SOFT_EDGE), 0.0)
        g = -(th[4] - th[5]) * dm_dq
        free = (th[2:4] > lo_log) & (th[2:4] < hi_log)  # a clipped half-axis does not move the residual
        return np.column_stack([
            g * (-2.0 * ux / ax), g * (-2.0 * uy / ay),
            g * (-2.0 * ux**2) * free[0], g * (-2.0 * uy**2) * free[1],
            -member, -(1.0 - member),
        ])

    lo_log, hi_log = np.log(0.01 * ext), np.log(3.0 * ext)
    x0 = np.array([e[0], e[1], np.log(e[2]), np.log(e[3]), m_in, m_out])
    sol = least_squares(resid, x0, jac=jac, method="lm", x_scale=[ext[0], ext[1], 1.0, 1.0, 1.0, 1.0],
                        max_nfev=ELLIPSE_REFINE_EVALS)
    sol.x[2:4] = np.exp(np.clip(sol.x[2:4], lo_log, hi_log))
    g = exact(sol.x[:4])
    return (g, sol.x[:4].copy()) if g > best else (best, np.asarray(e, float))
