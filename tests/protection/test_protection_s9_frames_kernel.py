"""compiled._frames_kernel (the searches' cone frames, one call) against the Python loop over
cone.cone_frame it replaced in general._frames, bit for bit: seeded random problems, subsets
of rows in any order, one row, none; arrays that do not fit are refused."""

from __future__ import annotations

import numpy as np
import pytest

from companion.protection import compiled, general
from companion.protection.cone import cone_frame


def _plain_frames(pr: general.Problem, direction: np.ndarray, rows: list[int]) -> np.ndarray:
    """general._frames as it was."""
    d = (float(direction[0]), float(direction[1]), float(direction[2]))
    v_r = pr.v_robot_m_s.tolist()
    ps, vos, rs = pr.p_rel_m.tolist(), pr.v_obstacle_m_s.tolist(), pr.radius_m.tolist()
    frames = []
    for i in rows:
        p, vo_i = ps[i], vos[i]
        w = (vo_i[0] - v_r[0], vo_i[1] - v_r[1], vo_i[2] - v_r[2])
        a, e1, e2, ca, sa = cone_frame((p[0], p[1], p[2]), w, d, rs[i])
        frames.append(
            [[ca * a[0], ca * a[1], ca * a[2]], [sa * e1[0], sa * e1[1], sa * e1[2]],
             [sa * e2[0], sa * e2[1], sa * e2[2]]]
        )  # fmt: skip
    return np.array(frames, dtype=np.float64).reshape(-1, 3, 3)


def _problem(rng: np.random.Generator, m: int) -> general.Problem:
    unit = rng.normal(size=(m, 3))
    unit /= np.linalg.norm(unit, axis=1)[:, None]
    p = unit * rng.uniform(3.0, 30.0, m)[:, None]  # |p| > R
    return general.Problem(
        rng.uniform(-5.0, 5.0, 3), p, rng.uniform(-6.0, 6.0, (m, 3)), rng.uniform(0.1, 2.0, m),
        (3.0,), 3.0, 3.0, -np.inf, np.inf, "angle",
    )  # fmt: skip


@pytest.mark.parametrize("seed", range(50))
def test_frames_kernel_is_the_python_loop(seed: int) -> None:
    rng = np.random.default_rng(seed)
    m = int(rng.integers(1, 12))
    pr = _problem(rng, m)
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    rows = rng.permutation(m)[: int(rng.integers(0, m + 1))]
    out = np.full((m, 3, 3), np.nan)
    general._frames_into(pr, d, rows.astype(np.int64), out)
    want = _plain_frames(pr, d, rows.tolist())
    assert out[rows].tobytes() == want.tobytes()
    rest = np.setdiff1d(np.arange(m), rows)
    assert np.isnan(out[rest]).all()  # rows not asked for are not written


def test_frames_that_do_not_fit_are_refused() -> None:
    pr = _problem(np.random.default_rng(3), 4)
    d = np.array([1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="do not fit"):
        general._frames_into(pr, d, np.array([4], dtype=np.int64), np.empty((4, 3, 3)))
    with pytest.raises(ValueError, match="do not fit"):
        general._frames_into(pr, d, np.array([3], dtype=np.int64), np.empty((3, 3, 3)))
    assert compiled._frames_kernel(
        pr.p_rel_m, pr.v_obstacle_m_s, pr.radius_m, pr.v_robot_m_s, d,
        np.array([0, 3], dtype=np.int64), np.empty((4, 3, 3)),
    )  # fmt: skip
