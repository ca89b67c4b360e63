"""The compiled assignment (assignment._assign_kernel, _assign_dense_kernel, _hungarian_kernel)
against the plain Python it replaced, written out here: connected groups of the gated graph,
each solved by Kuhn-Munkres with potentials in Python floats on its rows and columns in
ascending order, and against a brute-force optimum on small matrices."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.perception.assignment import (
    _assign_dense,
    _hungarian_rows_le_cols,
    assign,
)

GATE = 13.82


def _hungarian_plain(cost: list[list[float]], m: int) -> list[int]:
    n = len(cost)
    inf = math.inf
    u, v = [0.0] * (n + 1), [0.0] * (m + 1)
    p, way = [0] * (m + 1), [0] * (m + 1)
    for i in range(1, n + 1):
        p[0] = i
        j0 = 0
        minv = [inf] * (m + 1)
        used = [False] * (m + 1)
        while True:
            used[j0] = True
            i0 = p[j0]
            delta, j1 = inf, 1
            for j in range(1, m + 1):
                if not used[j]:
                    cur = cost[i0 - 1][j - 1] - u[i0] - v[j]
                    if cur < minv[j]:
                        minv[j], way[j] = cur, j0
                    if minv[j] < delta:
                        delta, j1 = minv[j], j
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
    out = [-1] * n
    for j in range(1, m + 1):
        if p[j] > 0:
            out[p[j] - 1] = j - 1
    return out


def _gated(c: float, gate: float) -> bool:
    return c <= gate and (math.isfinite(gate) or math.isfinite(c))


def _dense_plain(cost: np.ndarray, gate: float) -> list[tuple[int, int]]:
    n, m = cost.shape
    big = gate * (min(n, m) + 1) + 1.0
    c = [[x if (math.isfinite(x) and x <= gate) else big for x in row] for row in cost.tolist()]
    if n <= m:
        pairs = list(enumerate(_hungarian_plain(c, m)))
    else:
        ct = [list(col) for col in zip(*c, strict=True)]
        pairs = [(i, j) for j, i in enumerate(_hungarian_plain(ct, n))]
    return [(i, j) for i, j in pairs if i >= 0 and j >= 0 and c[i][j] <= gate]


def _assign_plain(cost: np.ndarray, gate: float) -> list[tuple[int, int]]:
    n, m = cost.shape
    parent = list(range(n + m))

    def root(a: int) -> int:
        while parent[a] != a:
            a = parent[a]
        return a

    edges = [(i, j) for i in range(n) for j in range(m) if _gated(float(cost[i, j]), gate)]
    for i, j in edges:
        ra, rb = root(i), root(n + j)
        if ra != rb:
            parent[ra] = rb
    pairs: list[tuple[int, int]] = []
    for r in sorted({root(i) for i, _ in edges}):
        rows = sorted({i for i, _ in edges if root(i) == r})
        cols = sorted({j for _, j in edges if root(n + j) == r})
        sub = cost[np.ix_(rows, cols)]
        pairs.extend((rows[a], cols[b]) for a, b in _dense_plain(sub, gate))
    return sorted(pairs)


def _brute_total(cost: np.ndarray, gate: float) -> tuple[int, float]:
    """The most pairs within the gate, and their least total cost, over every matching."""
    n, m = cost.shape
    best = (0, 0.0)
    for k in range(1, min(n, m) + 1):
        for rows in itertools.combinations(range(n), k):
            for cols in itertools.permutations(range(m), k):
                cs = [float(cost[i, j]) for i, j in zip(rows, cols, strict=True)]
                if all(_gated(c, gate) for c in cs):
                    total = sum(cs)
                    if k > best[0] or (k == best[0] and total < best[1]):
                        best = (k, total)
    return best


def _random_cost(rng: np.random.Generator, n: int, m: int, p_out: float) -> np.ndarray:
    cost = rng.uniform(0.0, 1.5 * GATE, size=(n, m))
    cost[rng.random((n, m)) < p_out] = np.inf
    return cost


@pytest.mark.parametrize("seed", range(40))
def test_assign_is_the_plain_groups_and_solver(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(1, 9)), int(rng.integers(1, 9))
    cost = _random_cost(rng, n, m, float(rng.uniform(0.0, 0.8)))
    assert assign(cost, GATE) == _assign_plain(cost, GATE)
    assert _assign_dense(cost, GATE) == _dense_plain(cost, GATE)


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 5), st.integers(1, 5), st.integers(0, 2**32 - 1))
def test_assign_is_optimal(n: int, m: int, seed: int) -> None:
    """As many pairs within the gate as any matching has, at the least total cost."""
    rng = np.random.default_rng(seed)
    cost = _random_cost(rng, n, m, 0.3)
    pairs = assign(cost, GATE)
    assert len({i for i, _ in pairs}) == len(pairs) == len({j for _, j in pairs})
    assert all(_gated(float(cost[i, j]), GATE) for i, j in pairs)
    k, total = _brute_total(cost, GATE)
    assert len(pairs) == k
    assert sum(float(cost[i, j]) for i, j in pairs) == pytest.approx(total, rel=1e-12, abs=1e-12)


def test_assign_edge_cases() -> None:
    assert assign(np.empty((0, 3)), GATE) == []
    assert assign(np.empty((3, 0)), GATE) == []
    assert assign(np.array([[1.0]]), GATE) == [(0, 0)]
    assert assign(np.array([[GATE + 1.0]]), GATE) == []
    # NaN and -inf are never gated by the solver's rule (finite and <= gate)
    odd = np.array([[np.nan, 1.0, 2.0], [1.0, -np.inf, 3.0], [2.0, 1.5, np.nan]])
    assert assign(odd, GATE) == _assign_plain(odd, GATE)
    # an infinite gate keeps the finite entries only
    wide = np.array([[1e9, np.inf], [np.inf, 2e9], [3e9, 4e9]])
    assert assign(wide, math.inf) == _assign_plain(wide, math.inf) == [(0, 0), (1, 1)]
    # ties: the first row, then the first column wins
    tie = np.ones((3, 3))
    assert assign(tie, GATE) == _assign_plain(tie, GATE) == [(0, 0), (1, 1), (2, 2)]
    # crossing obstacles keep their identities
    crossing = np.array([[4.0, 1.0], [1.0, 4.0], [1.2, 4.5]])
    assert assign(crossing, GATE) == _assign_plain(crossing, GATE)


@pytest.mark.parametrize(("n", "m"), [(1, 1), (1, 6), (4, 4), (5, 9), (40, 45)])
def test_hungarian_kernel_is_the_plain_solver(n: int, m: int) -> None:
    rng = np.random.default_rng(n * 100 + m)
    c = rng.uniform(0.0, 10.0, size=(n, m))
    assert _hungarian_rows_le_cols(c).tolist() == _hungarian_plain(c.tolist(), m)
    # a transposed view (the kernel takes any layout)
    ct = np.ascontiguousarray(c.T).T
    assert _hungarian_rows_le_cols(ct).tolist() == _hungarian_plain(c.tolist(), m)


def test_exact_ties_go_to_the_first_rows_in_ascending_order() -> None:
    # Row 1 takes column 1 (cost 0); rows 4, 6 and 8 then tie for column 0 (cost 1): the
    # first of them in ascending order wins. (The review's case: a Python set of
    # {1, 4, 6, 8} iterates 8 first, so the old grouping paired (8, 0) instead.)
    c = np.full((9, 2), 9.0)
    c[1], c[4], c[6], c[8] = [1, 0], [1, 1], [1, 0], [1, 0]
    pairs = assign(c, 1.0)
    assert sum(c[r, k] for r, k in pairs) == 1.0  # optimal: one pair at 0, one at 1
    assert pairs == [(1, 1), (4, 0)]
