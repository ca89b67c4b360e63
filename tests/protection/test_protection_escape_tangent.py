"""cone.escape_tangent (one kernel after numpy's arcsin) against its row-wise numpy form.

The escape's candidates feed a search whose answer is recorded and replayed bit for bit, so the
kernel must give the numpy form's bits exactly: on seeded random rows, and on the edge cases
(no rows, one, a robot at rest, an obstacle at the robot, a velocity along the axis, so that
every fallback of the perpendicular is taken).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from companion.protection.cone import escape_tangent

F64 = NDArray[np.float64]
TINY = 1e-12


def _dot(a: F64, b: F64) -> F64:
    return np.asarray(a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2])


def _norm(x: F64) -> F64:
    return np.asarray(np.sqrt(_dot(x, x)))


def _unit(x: F64) -> tuple[F64, F64]:
    n = _norm(x)
    return x / np.where(n > TINY, n, 1.0)[..., None], n


def _perp(a: F64, h1: F64, h2: F64) -> F64:
    """Unit rows normal to a: along h1's part normal to a, else h2's, else a cross product."""
    out = np.full(a.shape, np.nan)
    done = np.zeros(a.shape[0], dtype=bool)
    for h in (h1, h2):
        x = h - _dot(h, a)[:, None] * a
        x -= _dot(x, a)[:, None] * a
        n = _norm(x)
        ok = (n > 1e-9 * np.maximum(_norm(h), TINY)) & (n > TINY) & ~done
        out[ok] = x[ok] / n[ok, None]
        done |= ok
    rest = np.flatnonzero(~done)
    if rest.size:
        e = np.zeros((rest.size, 3))
        e[np.arange(rest.size), np.argmin(np.abs(a[rest]), axis=1)] = 1.0
        x = np.cross(a[rest], e)
        out[rest] = x / _norm(x)[:, None]
    return out


def _numpy_escape_tangent(p: F64, v_r: F64, v_o: F64, speed: F64) -> F64:
    c_hat, cn = _unit(v_o)
    a, _ = _unit(-p)
    d, _ = _unit(v_r)
    away = _perp(c_hat, -a, -d)
    gamma = np.arcsin(np.clip(speed / np.where(cn > TINY, cn, 1.0), 0.0, 1.0))
    wn = np.sqrt(np.maximum(cn * cn - speed * speed, 0.0))
    w_dir = np.cos(gamma)[:, None] * c_hat + np.sin(gamma)[:, None] * away
    return np.asarray(v_o - wn[:, None] * w_dir)


def _bits(x: F64) -> list[int]:
    return np.ascontiguousarray(x, dtype=np.float64).view(np.int64).ravel().tolist()


def test_escape_tangent_equals_the_numpy_form_bit_for_bit() -> None:
    rng = np.random.default_rng(2026)
    for k in range(3000):
        n = 1 + k % 6
        p = rng.normal(size=(n, 3)) * rng.choice([0.1, 1.0, 10.0, 100.0])
        v_r = rng.normal(size=(n, 3)) * rng.choice([0.5, 3.0, 10.0])
        v_o = rng.normal(size=(n, 3)) * rng.choice([1.0, 5.0, 20.0])
        if k % 5 == 1:
            v_r[0] = 0.0  # at rest: no direction to lean on
        if k % 7 == 2:
            v_o[0] = 3.0 * (p[0] / np.linalg.norm(p[0]))  # along the axis: first hint fails
        if k % 11 == 3:
            v_o[0], v_r[0] = 2.0 * p[0], -p[0]  # both hints along the axis
        speed = np.linalg.norm(v_o, axis=1) * rng.uniform(0.01, 0.999, n)
        got = escape_tangent(p, v_r, v_o, speed)
        assert got.shape == (n, 3)
        assert _bits(got) == _bits(_numpy_escape_tangent(p, v_r, v_o, speed)), k


def test_escape_tangent_edge_rows() -> None:
    empty = np.zeros((0, 3))
    assert escape_tangent(empty, empty, empty, np.zeros(0)).shape == (0, 3)
    p = np.array([[10.0, 0.0, 0.0]])
    v_o = np.array([[-6.0, 0.0, 0.0]])  # straight at the robot, faster than it
    for v_r in (np.array([[4.0, 0.0, 0.0]]), np.zeros((1, 3)), np.array([[0.0, 4.0, 0.0]])):
        got = escape_tangent(p, v_r, v_o, np.array([4.0]))
        assert _bits(got) == _bits(_numpy_escape_tangent(p, v_r, v_o, np.array([4.0])))
        # at the robot's speed, and the relative velocity as far off the axis as it can be
        assert abs(float(np.linalg.norm(got)) - 4.0) < 1e-12
        w = v_o[0] - got[0]
        assert abs(float(np.linalg.norm(w)) - np.sqrt(36.0 - 16.0)) < 1e-12
    # a column view (not contiguous) gives the same bits as a copy
    rows = np.random.default_rng(3).normal(size=(4, 9))
    p4, v_r4, v_o4 = rows[:, 0:3], rows[:, 3:6], rows[:, 6:9] * 5.0
    speed = np.full(4, 0.5)
    a = escape_tangent(p4, v_r4, v_o4, speed)
    c = np.ascontiguousarray
    b = escape_tangent(c(p4), c(v_r4), c(v_o4), speed)
    assert _bits(a) == _bits(b)
