"""Minimum-cost assignment (Hungarian / Kuhn-Munkres with potentials, O(n^2 m)) and gating.

scipy is not a dependency, and greedy nearest-neighbour swaps identities when two obstacles cross;
the optimal assignment on the gated cost matrix does not.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from companion.jit import kernel


def _hungarian_rows_le_cols(cost: NDArray[np.float64]) -> NDArray[np.intp]:
    """For n <= m: column assigned to each row, minimising the total cost."""
    n, m = cost.shape
    INF = math.inf
    u = np.zeros(n + 1)
    v = np.zeros(m + 1)
    p = np.zeros(m + 1, dtype=np.intp)  # p[j]: row (1-based) matched to column j
    way = np.zeros(m + 1, dtype=np.intp)
    for i in range(1, n + 1):
        p[0] = i
        j0 = 0
        minv = np.full(m + 1, INF)
        used = np.zeros(m + 1, dtype=bool)
        while True:
            used[j0] = True
            i0 = p[j0]
            cur = cost[i0 - 1, :] - u[i0] - v[1:]
            free = ~used[1:]
            better = free & (cur < minv[1:])
            minv[1:][better] = cur[better]
            way[1:][better] = j0
            cand = np.where(free, minv[1:], INF)
            j1 = int(np.argmin(cand)) + 1
            delta = cand[j1 - 1]
            used_idx = np.flatnonzero(used)
            u[p[used_idx]] += delta
            v[used_idx] -= delta
            minv[1:][free] -= delta
            j0 = j1
            if p[j0] == 0:
                break
        while True:
            j1 = way[j0]
            p[j0] = p[j1]
            j0 = j1
            if j0 == 0:
                break
    row_to_col = np.full(n, -1, dtype=np.intp)
    for j in range(1, m + 1):
        if p[j] > 0:
            row_to_col[p[j] - 1] = j - 1
    return row_to_col


def _hungarian_small(cost: list[list[float]], m: int) -> list[int]:
    """:func:`_hungarian_rows_le_cols` in Python floats, for small groups (a handful of tracks
    near each other), where each numpy call costs more than its arithmetic. The same steps in
    the same order (first minimum on ties, as np.argmin), so the same pairs."""
    n = len(cost)
    INF = math.inf
    u = [0.0] * (n + 1)
    v = [0.0] * (m + 1)
    p = [0] * (m + 1)
    way = [0] * (m + 1)
    cols = range(1, m + 1)
    for i in range(1, n + 1):
        p[0] = i
        j0 = 0
        minv = [INF] * (m + 1)
        used = [False] * (m + 1)
        while True:
            used[j0] = True
            i0 = p[j0]
            row = cost[i0 - 1]
            ui = u[i0]
            delta = INF
            j1 = 1
            for j in cols:
                if not used[j]:
                    cur = row[j - 1] - ui - v[j]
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
    row_to_col = [-1] * n
    for j in cols:
        if p[j] > 0:
            row_to_col[p[j] - 1] = j - 1
    return row_to_col


# Groups up to this many cost entries are solved in Python floats: measured faster than the
# numpy solver up to 40 x 40 (6x at 10 x 10); larger ones (a crowd) keep the numpy solver.
_SMALL_GROUP = 1600


def assign(cost: NDArray[np.float64], gate: float) -> list[tuple[int, int]]:
    """Pairs (row, col) of the minimum-cost assignment, keeping only pairs with cost <= gate.

    Entries above the gate are never paired: they are replaced by a cost larger than any sum of
    gated costs, so the solver prefers leaving a row unmatched over a pair outside the gate.
    The common cases need no solver (:func:`shortcut_pairs`); otherwise the gated graph is
    split into connected groups first (obstacles apart from each other form groups of one
    track and one segment).
    """
    n, m = cost.shape
    if n == 0 or m == 0:
        return []
    short = shortcut_pairs(cost, gate)
    if short is not None:
        return short
    gated = np.isfinite(cost) & (cost <= gate) if not math.isfinite(gate) else cost <= gate
    rows, cols = np.nonzero(gated)
    rows_l, cols_l = rows.tolist(), cols.tolist()
    parent = list(range(n + m))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for i, j in zip(rows_l, cols_l, strict=True):
        ra, rb = find(i), find(n + j)
        if ra != rb:
            parent[ra] = rb
    groups: dict[int, tuple[list[int], list[int]]] = {}
    for i in set(rows_l):
        groups.setdefault(find(i), ([], []))[0].append(i)
    for j in set(cols_l):
        groups.setdefault(find(n + j), ([], []))[1].append(j)
    pairs: list[tuple[int, int]] = []
    for g_rows, g_cols in groups.values():
        if len(g_rows) == 1 and len(g_cols) == 1:
            pairs.append((g_rows[0], g_cols[0]))
            continue
        sub = cost[np.ix_(g_rows, g_cols)]
        pairs.extend((g_rows[i], g_cols[j]) for i, j in _assign_dense(sub, gate))
    return sorted(pairs)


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
    row_n = np.zeros(n, dtype=np.int64)
    col_n = np.zeros(m, dtype=np.int64)
    best = np.full(n, np.inf)
    second = np.full(n, np.inf)
    best_col = np.full(n, -1, dtype=np.int64)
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


def _assign_dense(cost: NDArray[np.float64], gate: float) -> list[tuple[int, int]]:
    n, m = cost.shape
    big = gate * (min(n, m) + 1) + 1.0
    c = np.where(np.isfinite(cost) & (cost <= gate), cost, big)
    small = n * m <= _SMALL_GROUP
    if n <= m:
        r2c = _hungarian_small(c.tolist(), m) if small else _hungarian_rows_le_cols(c).tolist()
        pairs = [(i, r2c[i]) for i in range(n)]
    else:
        c2r = _hungarian_small(c.T.tolist(), n) if small else _hungarian_rows_le_cols(c.T).tolist()
        pairs = [(c2r[j], j) for j in range(m)]
    return [(i, j) for i, j in pairs if j >= 0 and i >= 0 and c[i, j] <= gate]
