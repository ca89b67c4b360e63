"""Minimum-cost assignment (Hungarian / Kuhn-Munkres with potentials, O(n^2 m)) and gating.

scipy is not a dependency, and greedy nearest-neighbour swaps identities when two obstacles cross;
the optimal assignment on the gated cost matrix does not.

Compiled (companion.jit): the whole assignment, shortcuts, groups and solver, is one kernel
(_assign_kernel), which the tracker's scan kernel calls itself: a scan whose obstacles are close
enough to need the solver costs no Python round trip.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from companion.jit import kernel

# A row's gated minimum is "clear" when every other entry of the row exceeds it by this much
# (relative to the matrix's largest gated cost): far more than the solver's rounding.
_CLEAR_MARGIN = 1e-9


def shortcut_pairs(cost: NDArray[np.float64], gate: float) -> list[tuple[int, int]] | None:
    """The solver's pairs without the solver, sorted, when one of two shortcuts applies
    (_shortcut_pairs_kernel); None otherwise."""
    n = cost.shape[0]
    rows, cols = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    k = _shortcut_pairs_kernel(np.asarray(cost, dtype=np.float64), float(gate), rows, cols)
    if k < 0:
        return None
    return list(zip(rows[:k].tolist(), cols[:k].tolist(), strict=True))


@kernel("int64(float64[:, :], float64, int64[:], int64[:])")
def _shortcut_pairs_kernel(
    cost: NDArray[np.float64], gate: float, rows: NDArray[np.int64], cols: NDArray[np.int64]
) -> int:
    """The optimal gated assignment of ``cost`` (n, m) into rows/cols (pairs by ascending row;
    their number returned) when it needs no solver, else -1. Gated: cost <= gate (and finite).

    1. No row or column gated with two others (obstacles apart): every connected group is
       one pair.
    2. Every gated row has one clear best column (all its other gated entries exceed it by
       more than _CLEAR_MARGIN (1 + the largest row minimum)) and no two rows share it
       (neighbouring obstacles each nearest their own segment). Why that is the solver's
       answer: each group then has at most as many rows as columns, so the solver gives every
       row of it a column; any such assignment costs at least the sum of its rows' minima,
       which this one attains, and any other costs more by at least one row's margin. So it
       is the unique optimum, and all its pairs are within the gate. Ties are refused.
    """
    n, m = cost.shape
    # (one int and one float allocation for the work arrays)
    iw = np.zeros(2 * n + m, dtype=np.int64)
    row_n, col_n, best_col = iw[0:n], iw[n : n + m], iw[n + m :]
    best_col[:] = -1
    fw = np.full(2 * n, np.inf)
    best, second = fw[0:n], fw[n:]
    unique = True
    finite_gate = np.isfinite(gate)
    for i in range(n):
        for j in range(m):
            c = cost[i, j]
            if not (c <= gate and (finite_gate or np.isfinite(c))):
                continue
            row_n[i] += 1
            col_n[j] += 1
            if row_n[i] > 1 or col_n[j] > 1:
                unique = False
            if best_col[i] < 0 or c < best[i]:  # the first minimum wins a tie
                second[i] = best[i]
                best[i] = c
                best_col[i] = j
            elif c < second[i]:
                second[i] = c
    k = 0
    if unique:
        for i in range(n):
            if best_col[i] >= 0:
                rows[k], cols[k] = i, best_col[i]
                k += 1
        return k
    taken = np.zeros(m, dtype=np.bool_)
    top = -np.inf
    for i in range(n):
        if best_col[i] >= 0:
            if taken[best_col[i]]:
                return -1
            taken[best_col[i]] = True
            top = max(top, best[i])
    margin = _CLEAR_MARGIN * (1.0 + top)
    for i in range(n):
        if best_col[i] >= 0:
            if not second[i] - best[i] > margin:
                return -1
            rows[k], cols[k] = i, best_col[i]
            k += 1
    return k


@kernel("void(float64[:, :], int64[:])")
def _hungarian_kernel(cost: NDArray[np.float64], row_to_col: NDArray[np.int64]) -> None:
    """The minimum-cost assignment of a dense (n, m) ``cost`` with n <= m (every row gets a
    column): row_to_col[i] (-1 for none: only with NaN costs). Kuhn-Munkres with potentials u,
    v, O(n^2 m); the first minimum wins a tie (as np.argmin)."""
    n, m = cost.shape
    u = np.zeros(n + 1)
    v = np.zeros(m + 1)
    p = np.zeros(m + 1, dtype=np.int64)  # p[j]: row (1-based) matched to column j
    way = np.zeros(m + 1, dtype=np.int64)
    minv = np.empty(m + 1)
    used = np.empty(m + 1, dtype=np.bool_)
    for i in range(1, n + 1):
        p[0] = i
        j0 = 0
        minv[:] = np.inf
        used[:] = False
        while True:
            used[j0] = True
            i0 = p[j0]
            ui = u[i0]
            delta = np.inf
            j1 = 1
            for j in range(1, m + 1):
                if not used[j]:
                    cur = cost[i0 - 1, j - 1] - ui - v[j]
                    if cur < minv[j]:
                        minv[j] = cur
                        way[j] = j0
                    if minv[j] < delta:
                        delta = minv[j]
                        j1 = j
            for j in range(m + 1):
                if used[j]:
                    u[p[j]] += delta
                    v[j] -= delta
                else:
                    minv[j] -= delta
            j0 = j1
            if p[j0] == 0:
                break
        while True:
            j1 = way[j0]
            p[j0] = p[j1]
            j0 = j1
            if j0 == 0:
                break
    row_to_col[:] = -1
    for j in range(1, m + 1):
        if p[j] > 0:
            row_to_col[p[j] - 1] = j - 1


@kernel("int64(float64[:, :], float64, int64[:], int64[:])")
def _assign_dense_kernel(
    cost: NDArray[np.float64], gate: float, rows: NDArray[np.int64], cols: NDArray[np.int64]
) -> int:
    """The gated minimum-cost assignment of one dense group (n, m) into rows/cols (their
    number returned; by ascending row when n <= m, by ascending column otherwise). Entries
    not gated (above the gate, not finite) cost ``big``, more than any sum of gated costs, so
    the solver prefers leaving a row unmatched; pairs at ``big`` are dropped. n > m is solved
    transposed (every column gets a row)."""
    n, m = cost.shape
    big = gate * (min(n, m) + 1) + 1.0
    c = np.empty((n, m))
    for i in range(n):
        for j in range(m):
            x = cost[i, j]
            c[i, j] = x if (np.isfinite(x) and x <= gate) else big
    k = 0
    if n <= m:
        r2c = np.empty(n, dtype=np.int64)
        _hungarian_kernel(c, r2c)
        for i in range(n):
            j = r2c[i]
            if j >= 0 and c[i, j] <= gate:
                rows[k], cols[k] = i, j
                k += 1
    else:
        c2r = np.empty(m, dtype=np.int64)
        _hungarian_kernel(c.T, c2r)
        for j in range(m):
            i = c2r[j]
            if i >= 0 and c[i, j] <= gate:
                rows[k], cols[k] = i, j
                k += 1
    return k


@kernel("int64(float64[:, :], float64, int64[:], int64[:])")
def _assign_kernel(
    cost: NDArray[np.float64], gate: float, rows: NDArray[np.int64], cols: NDArray[np.int64]
) -> int:
    """:func:`assign` into rows/cols (n,) (pairs by ascending row; their number returned):
    the shortcuts (_shortcut_pairs_kernel) when they apply, else the gated graph split into
    connected groups (union-find over rows and columns), each group of one row and one column
    a pair and every other solved densely (_assign_dense_kernel) on its rows and columns in
    ascending order."""
    k = _shortcut_pairs_kernel(cost, gate, rows, cols)
    if k >= 0:
        return k
    n, m = cost.shape
    finite_gate = np.isfinite(gate)
    parent = np.arange(n + m)
    row_in = np.zeros(n, dtype=np.bool_)  # rows and columns with a gated entry
    col_in = np.zeros(m, dtype=np.bool_)
    for i in range(n):
        for j in range(m):
            c = cost[i, j]
            if c <= gate and (finite_gate or np.isfinite(c)):
                row_in[i] = col_in[j] = True
                ra, rb = i, n + j  # their roots (path halving), then joined
                while parent[ra] != ra:
                    parent[ra] = parent[parent[ra]]
                    ra = parent[ra]
                while parent[rb] != rb:
                    parent[rb] = parent[parent[rb]]
                    rb = parent[rb]
                if ra != rb:
                    parent[ra] = rb
    root = np.empty(n + m, dtype=np.int64)
    for a in range(n + m):
        r = a
        while parent[r] != r:
            r = parent[r]
        root[a] = r
    row_to_col = np.full(n, -1, dtype=np.int64)
    done = np.zeros(n + m, dtype=np.bool_)  # groups solved, by root
    g_rows = np.empty(n, dtype=np.int64)
    g_cols = np.empty(m, dtype=np.int64)
    sub_rows = np.empty(max(n, m), dtype=np.int64)
    sub_cols = np.empty(max(n, m), dtype=np.int64)
    for i in range(n):
        if not row_in[i] or done[root[i]]:
            continue
        r = root[i]
        done[r] = True
        nr = nc = 0
        for a in range(i, n):
            if row_in[a] and root[a] == r:
                g_rows[nr] = a
                nr += 1
        for j in range(m):
            if col_in[j] and root[n + j] == r:
                g_cols[nc] = j
                nc += 1
        if nr == 1 and nc == 1:
            row_to_col[g_rows[0]] = g_cols[0]
            continue
        sub = np.empty((nr, nc))
        for a in range(nr):
            for b in range(nc):
                sub[a, b] = cost[g_rows[a], g_cols[b]]
        q = _assign_dense_kernel(sub, gate, sub_rows, sub_cols)
        for u in range(q):
            row_to_col[g_rows[sub_rows[u]]] = g_cols[sub_cols[u]]
    k = 0
    for i in range(n):
        if row_to_col[i] >= 0:
            rows[k], cols[k] = i, row_to_col[i]
            k += 1
    return k


def assign(cost: NDArray[np.float64], gate: float) -> list[tuple[int, int]]:
    """Pairs (row, col) of the minimum-cost assignment, keeping only pairs with cost <= gate,
    sorted (_assign_kernel).

    Entries above the gate are never paired: they are replaced by a cost larger than any sum of
    gated costs, so the solver prefers leaving a row unmatched over a pair outside the gate.
    The common cases need no solver (:func:`shortcut_pairs`); otherwise the gated graph is
    split into connected groups first (obstacles apart from each other form groups of one
    track and one segment), each solved on its rows and columns in ascending order (ties:
    the first row, then the first column, wins). Until session 14 the groups' rows came in a
    Python set's order, which is not ascending once an index wraps the set's table: of two
    assignments of exactly equal total cost the other could be chosen then. Exactly equal
    costs do not occur with the tracker's Mahalanobis costs in practice (every golden
    recording reproduces); the ascending order is deterministic and tested.
    """
    n = cost.shape[0]
    if n == 0 or cost.shape[1] == 0:
        return []
    rows, cols = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    k = _assign_kernel(np.asarray(cost, dtype=np.float64), float(gate), rows, cols)
    return list(zip(rows[:k].tolist(), cols[:k].tolist(), strict=True))


def _assign_dense(cost: NDArray[np.float64], gate: float) -> list[tuple[int, int]]:
    """The gated assignment of one dense group, without the split into groups or the
    shortcuts (_assign_dense_kernel): pairs by ascending row (n <= m) or column."""
    n, m = cost.shape
    rows, cols = np.empty(max(n, m), dtype=np.int64), np.empty(max(n, m), dtype=np.int64)
    k = _assign_dense_kernel(np.asarray(cost, dtype=np.float64), float(gate), rows, cols)
    return list(zip(rows[:k].tolist(), cols[:k].tolist(), strict=True))


def _hungarian_rows_le_cols(cost: NDArray[np.float64]) -> NDArray[np.intp]:
    """For n <= m: column assigned to each row, minimising the total cost (_hungarian_kernel)."""
    out = np.empty(cost.shape[0], dtype=np.int64)
    _hungarian_kernel(np.asarray(cost, dtype=np.float64), out)
    return out


def _hungarian_small(cost: list[list[float]], m: int) -> list[int]:
    """:func:`_hungarian_rows_le_cols` of a matrix given as lists (n rows of m)."""
    a = np.array(cost, dtype=np.float64).reshape(len(cost), m)
    out: list[int] = _hungarian_rows_le_cols(a).tolist()
    return out
