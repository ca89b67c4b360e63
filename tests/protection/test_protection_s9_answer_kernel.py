"""assess._answer_kernel (a threat answer's command, norms, rotation and closest approach in one
call) against the plain-float Python it replaced in solver.decide_fields, bit for bit: seeded
random velocities (the robot at rest, the answer equal to it, commands over and under the
bound, huge and tiny magnitudes) and obstacle sets (none, one, many)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.protection import assess

Vec = tuple[float, float, float]


def _norm(v: Vec) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _angle_deg(a: Vec, b: Vec, na: float, nb: float) -> float:
    if na <= 1e-12 or nb <= 1e-12:
        return 0.0
    cross = (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])
    return math.degrees(math.atan2(_norm(cross), a[0] * b[0] + a[1] * b[1] + a[2] * b[2]))


def _command(v_new: Vec, v_r: Vec, tau: float, amax: float) -> Vec:
    a = ((v_new[0] - v_r[0]) / tau, (v_new[1] - v_r[1]) / tau, (v_new[2] - v_r[2]) / tau)
    n = _norm(a)
    scale = amax / n if n > amax else 1.0
    return (a[0] * scale, a[1] * scale, a[2] * scale)


def _closest(pv: np.ndarray, v: Vec) -> float:
    """The least closest approach over all future time, written with numpy per obstacle."""
    d_min = math.inf
    for p, vo in zip(pv[:, 0], pv[:, 1], strict=True):
        w = vo - np.array(v)
        w2 = float(w @ w)
        t = max(-float(p @ w) / w2, 0.0) if w2 > 1e-12 else 0.0
        d_min = min(d_min, float(np.linalg.norm(p + w * t)))
    return d_min


@pytest.mark.parametrize("seed", range(60))
def test_answer_kernel_is_the_python(seed: int) -> None:
    rng = np.random.default_rng(seed)
    scale = [1.0, 1e-9, 1e3][seed % 3]
    v_r: Vec = tuple((rng.uniform(-8.0, 8.0, 3) * scale).tolist())  # type: ignore[assignment]
    if seed % 7 == 0:
        v_r = (0.0, 0.0, 0.0)
    v_new: Vec = tuple(rng.uniform(-8.0, 8.0, 3).tolist())  # type: ignore[assignment]
    if seed % 11 == 0:
        v_new = v_r
    tau, amax = [(0.1, 6.0), (2.0, 50.0), (1e-3, 1e-2)][seed % 3]
    m = int(rng.integers(0, 8))
    pv = np.empty((m, 2, 3))
    pv[:, 0] = rng.uniform(-40.0, 40.0, (m, 3))
    pv[:, 1] = rng.uniform(-6.0, 6.0, (m, 3))
    ax, ay, az, n_new, cross_n, dot, d_new = assess._answer_kernel(pv, *v_new, *v_r, tau, amax)
    assert (ax, ay, az) == _command(v_new, v_r, tau, amax)
    assert n_new == _norm(v_new)
    speed = _norm(v_r)
    got = 0.0 if speed <= 1e-12 or n_new <= 1e-12 else math.degrees(math.atan2(cross_n, dot))
    assert got == _angle_deg(v_r, v_new, speed, n_new)
    assert d_new == assess.closest_m(pv, v_new)
    assert d_new == pytest.approx(_closest(pv, v_new), rel=1e-9, abs=1e-9) or m == 0
    assert m or d_new == math.inf


def test_positional_hint_and_fields_are_the_classes_own() -> None:
    import dataclasses

    from companion.protection import solver

    h = solver._hint((1.0, -2.0, 0.5), True, (3, 7), 4)
    assert type(h) is solver.Hint and h == solver.Hint((1.0, -2.0, 0.5), True, (3, 7), 4)
    assert dataclasses.astuple(h) == ((1.0, -2.0, 0.5), True, (3, 7), 4)
    with pytest.raises(dataclasses.FrozenInstanceError):
        h.feasible = False  # type: ignore[misc]
    rows = solver.ObstacleArrays.from_rows(
        np.array([[10.0, 0.5, 0.0], [12.0, -3.0, 0.0]]),
        np.array([[-1.0, 0.0, 0.0], [0.0, 6.0, 0.0]]),
        np.array([1.0, 0.5]),
        (1, 2),
    )
    assert rows is not None
    for v in ((5.0, 0.0, 0.0), (0.0, -5.0, 0.0)):  # a threat (head-on), and clear
        f = solver.decide_fields(v, rows, 20.0)
        assert type(f) is solver.DecisionFields and f._asdict()["threat"] == f.threat
        assert f == solver.DecisionFields(*f)
    assert solver.decide_fields((5.0, 0.0, 0.0), rows, 20.0).threat
    assert not solver.decide_fields((0.0, -5.0, 0.0), rows, 20.0).threat
