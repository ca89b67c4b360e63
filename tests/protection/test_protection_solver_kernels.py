"""The solver's per-scan kernels against the plain Python they replaced.

assess.first_tangent (each threat's own least rotation, checked against every cone in reach)
must pick what a loop of cone.min_rotation_fast and assess.first_clear picks;
assess.first_fit_clear (the warm answer's fit and safety check) what a list filter followed by
first_clear picks; warm.candidate_rows must come best first. Seeded random scenes, with the
edge cases: no candidate, every candidate out of the altitude limits, NaN rows, one threat.
"""

from __future__ import annotations

import math

import numpy as np

from companion.protection import assess, warm
from companion.protection.cone import min_rotation_fast
from companion.protection.config import ProtectionConfig
from companion.protection.scenarios import ten_obstacle_sequences
from companion.protection.solver import ObstacleEstimate, vertical_limits

CFG = ProtectionConfig()
Vec = tuple[float, float, float]


def _norm(v: Vec) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _scenes() -> list[tuple[Vec, list[ObstacleEstimate]]]:
    seqs = ten_obstacle_sequences(
        12, 25, 515, CFG, radius_offset_m=-1.5, filler_range_m=(6.0, 30.0),
        filler_radius_m=(0.2, 1.0),
    )  # fmt: skip
    out = []
    for seq in seqs:
        for v_r, obs in seq:
            a, b, c = v_r.tolist()
            out.append(((a, b, c), obs))
    return out


def _loop_first_tangent(
    found: assess.Assessment, hot: list[int], v_r: Vec, speed: float, lo: float, hi: float
) -> tuple[int, Vec] | None:
    """The loop first_tangent replaced, as it was."""
    for k in hot:
        (px, py, pz), (vx, vy, vz) = found.pv[k].tolist()
        r = float(found.table[k, assess.SAFETY_RADIUS])
        got = min_rotation_fast((px, py, pz), v_r, (vx, vy, vz), r, speed)
        if got is None or not lo - 1e-9 <= got[0][2] <= hi + 1e-9:
            continue
        if assess.first_clear(found, found.reach, [got[0]], skip=k, shortcut=True) == 0:
            return k, got[0]
    return None


def test_first_tangent_is_the_loop_it_replaced() -> None:
    compared = taken = all_tried = 0
    for n, (v_r, obs) in enumerate(_scenes()):
        found = assess.assess(obs, v_r, CFG)
        if not found.hot or found.inside:
            continue
        hot = sorted(
            found.hot,
            key=lambda i: (found.table[i, assess.T_CONTACT], found.table[i, assess.D_CPA]),
        )
        # altitude limits from none to tight, so that some tangents are refused for them
        lo, hi = vertical_limits((None, 20.0, 2.0, 0.3)[n % 4], CFG)
        speed = _norm(v_r)
        want = _loop_first_tangent(found, hot, v_r, speed, lo, hi)
        assert assess.first_tangent(found, hot, v_r, speed, lo, hi) == want
        compared += 1
        taken += want is not None
        all_tried += want is None and len(hot) > 1  # every threat's tangent made and refused
    assert compared > 100 and taken > 20 and all_tried > 20, (compared, taken, all_tried)


def test_first_fit_clear_is_the_filter_it_replaced() -> None:
    rng = np.random.default_rng(61)
    compared = hits = 0
    for n, (v_r, obs) in enumerate(_scenes()[::3]):
        found = assess.assess(obs, v_r, CFG)
        if not found.hot:
            continue
        speed = _norm(v_r)
        hx, hy, hz = (np.asarray(v_r) * rng.uniform(0.9, 1.1, 3)).tolist()
        hint = (hx, hy, hz)
        near = 0.1 * max(_norm(hint), 1.0)
        lo, hi = ((-math.inf, math.inf), (-0.5, 0.5), (0.2, 0.1))[n % 3]  # the last: empty
        # rows on and off the speed sphere, near and far from the hint, some NaN
        dirs = rng.normal(size=(8, 3))
        rows = dirs / np.linalg.norm(dirs, axis=1)[:, None] * speed
        rows[::3] *= 1.0 + rng.choice([0.0, 1e-12, 1e-6], size=rows[::3].shape[0])[:, None]
        rows[1] = np.asarray(hint) / _norm(hint) * speed
        if n % 5 == 0:
            rows[2] = math.nan
        fit = [
            (x, y, z)
            for x, y, z in rows.tolist()
            if lo - 1e-9 <= z <= hi + 1e-9
            and not abs(_norm((x, y, z)) - speed) > 1e-9
            and not _norm((x - hint[0], y - hint[1], z - hint[2])) > near
        ]
        first = assess.first_clear(found, found.reach, fit) if fit else -1
        want = fit[first] if first >= 0 else None
        got = assess.first_fit_clear(found, found.reach, rows, lo, hi, speed, hint, near)
        assert (None if got < 0 else tuple(rows[got].tolist())) == want
        compared += 1
        hits += want is not None
    assert compared > 30 and hits > 0, (compared, hits)
    # no rows at all
    v_r, obs = _scenes()[0]
    found = assess.assess(obs, v_r, CFG)
    empty = np.zeros((0, 3))
    assert assess.first_fit_clear(found, found.reach, empty, -1.0, 1.0, 1.0, v_r, 1.0) == -1


def test_candidate_rows_come_best_first() -> None:
    rows_seen = 0
    for v_r, obs in _scenes()[::2]:
        found = assess.assess(obs, v_r, CFG)
        if not found.hot or found.inside:
            continue
        reach = found.reach
        sub = found.pv[reach]
        r = found.table[reach, assess.SAFETY_RADIUS]
        for hint in (v_r, (v_r[0], v_r[1] + 0.5, v_r[2] - 0.3)):
            got = warm.candidate_rows(v_r, sub[:, 0], sub[:, 1], r, -2.0, 2.0, hint)
            listed = warm.candidates(v_r, sub[:, 0], sub[:, 1], r, -2.0, 2.0, hint)
            if got is None:
                assert listed is None
                continue
            assert listed == [tuple(v) for v in got.tolist()]
            speed = _norm(v_r)
            d = np.asarray(v_r) / speed
            score = got @ d
            assert (np.diff(score) <= 1e-12 * speed).all(), score
            rows_seen += got.shape[0]
    assert rows_seen > 20, rows_seen


def test_candidate_rows_of_indexes_the_assessment_as_its_copies_would() -> None:
    # the solver's form: the obstacles in reach by index in the assessment's own (strided)
    # arrays, bit for bit what candidate_rows gives on the copied rows
    compared = 0
    for v_r, obs in _scenes():
        found = assess.assess(obs, v_r, CFG)
        if not found.hot:
            continue
        reach = found.reach
        sub = found.pv[reach]
        r = found.table[reach, assess.SAFETY_RADIUS]
        speed = _norm(v_r)
        for hint in (v_r, (v_r[0] + 0.3, v_r[1] - 0.5, v_r[2] + 0.2)):
            for lo, hi in ((-2.0, 2.0), (-math.inf, math.inf), (hint[2] - 0.1, hint[2] + 0.1)):
                want = warm.candidate_rows(v_r, sub[:, 0], sub[:, 1], r, lo, hi, hint)
                got = warm.candidate_rows_of(
                    v_r, speed, found.pv[:, 0], found.pv[:, 1],
                    found.table[:, assess.SAFETY_RADIUS], found.reach_rows, lo, hi, hint,
                )  # fmt: skip
                assert (got is None) == (want is None)
                if got is not None and want is not None:
                    assert got.tobytes() == want.tobytes()
                    compared += 1
    assert compared > 30, compared
    assert found.reach_rows.tolist() == found.reach
    # an index beyond the rows: not applied (None), never read beyond them
    p, vo, r = found.pv[:, 0], found.pv[:, 1], found.table[:, assess.SAFETY_RADIUS]
    for bad in ([p.shape[0]], [-1], [0, 10**6]):
        idx = np.array(bad, dtype=np.int64)
        assert warm.candidate_rows_of(v_r, speed, p, vo, r, idx, -2.0, 2.0, v_r) is None
