"""escapes = "horizontal", every obstacle in reach (the daemon's wall of obstacles): the solver
hands the assessment's rows to the least rotation and the escape as views, not copies. The
answers are those of the copied problem, bit for bit, the rows are not written, and the
reasons (remembered between scans) are the strings they were built as."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.protection import assess, general, horizontal, solver
from companion.protection.config import ProtectionConfig

H = ProtectionConfig(escapes="horizontal")

ahead = st.floats(2.0, 30.0, allow_nan=False)
offset = st.floats(-4.0, 4.0, allow_nan=False)
ovel = st.floats(-4.0, 4.0, allow_nan=False)
obstacle = st.tuples(ahead, offset, offset, ovel, ovel, ovel, st.floats(0.1, 1.5))
vd = st.floats(-1.0, 1.0, allow_nan=False)


def _copied(v_r: solver.Vec, found: assess.Assessment, vd_kept: float) -> general.Problem:
    """The problem of the obstacles in reach, copied out (what _problem makes)."""
    rows = found.reach_rows
    speed = solver._norm(v_r)
    return general.Problem(
        np.array(v_r), found.pv[rows, 0].copy(), found.pv[rows, 1].copy(),
        found.table[rows, assess.SAFETY_RADIUS].copy(), (speed,), speed, speed, vd_kept,
        vd_kept, "angle",
    )  # fmt: skip


def _reference(
    v_r: solver.Vec, found: assess.Assessment, hot: list[int], note: str, vd_kept: float
) -> tuple[solver.Vec, bool, str]:
    """_solve_horizontal's answer and reason as they were made before the views and the memo."""
    pr = _copied(v_r, found, vd_kept)
    if not found.inside:
        got = horizontal.least_rotation_rows(found.pv, found.table, found.reach_rows, pr)
        if got is not None:
            names = ", ".join(map(str, hot))
            return (
                (float(got[0]), float(got[1]), float(got[2])),
                True,
                f"turned about the vertical to pass obstacle(s) {names} on or outside their "
                f"safety cones, vertical speed kept{note}",
            )
    esc = horizontal.escape(pr)
    if found.inside:
        why = f"already inside the safety radius of obstacle(s) {', '.join(map(str, found.inside))}"
    else:
        why = "no velocity at the allowed speeds and this vertical speed clears every safety sphere"
    return (
        (float(esc[0]), float(esc[1]), float(esc[2])),
        False,
        f"no safe velocity ({why}): best horizontal escape{note}",
    )


@settings(max_examples=150, deadline=None)
@given(
    st.floats(2.0, 8.0, allow_nan=False),
    vd,
    st.lists(obstacle, min_size=1, max_size=10),
    st.sampled_from([None, 20.0, 2.0]),
)
def test_rows_as_views_answer_as_copies(
    speed: float, v_down: float, obs: list[tuple[float, ...]], altitude_m: float | None
) -> None:
    v_r = (speed, 0.0, v_down)
    p = np.array([[x, y, 0.3 * z] for x, y, z, *_ in obs])
    v = np.array([[a, b, c] for *_, a, b, c, _r in obs])
    r = np.array([o[-1] for o in obs])
    found = assess.assess_rows(p, v, r, v_r, H)
    assert found is not None
    if not found.hot:
        return
    # (every obstacle in reach: the views; else the copies, as before: both checked)
    pv, table = found.pv.copy(), found.table.copy()
    vd_min, vd_max = solver.vertical_limits(altitude_m, H)
    vd_kept = horizontal.kept_vertical_speed(v_r[2], vd_min, vd_max)
    note = ""
    if vd_kept != v_r[2]:
        limit = "floor" if vd_kept < v_r[2] else "ceiling"
        note = f", but the {limit} limit wins: {v_r[2]:.3f} -> {vd_kept:.3f} m/s down"
    want = _reference(v_r, found, found.hot, note, vd_kept)
    for _ in range(2):  # (the second time, the reason remembered)
        got = solver._solve_horizontal(
            v_r, solver._norm(v_r), found, found.hot, vd_min, vd_max, H
        )  # fmt: skip
        assert got[:3] == want  # the same floats, bit for bit, and the same reason
        assert got[3] == "global"
    # the rows were read, not written
    assert np.array_equal(found.pv, pv) and np.array_equal(found.table, table)


def test_reason_memo_is_bounded() -> None:
    solver._TURNED.clear()
    for k in range(solver._PASSED_MAX + 5):
        assert solver._turned_horizontally([k], True, "").endswith(
            f"obstacle(s) {k} on or outside their safety cones, vertical speed kept"
        )
    assert len(solver._TURNED) <= solver._PASSED_MAX
    assert solver._escaped_horizontally([3, 4], "") == (
        "no safe velocity (already inside the safety radius of obstacle(s) 3, 4): best "
        "horizontal escape"
    )
