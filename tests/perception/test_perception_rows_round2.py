"""The tracker reads a scan as segmentation's MeasurementRows and the scan middle's (4, 3)
block; hand-made inputs (a list of Measurement objects, a plain ScanPoints) are converted to
the same thing and decide identically; ScanResult keeps the associations flat."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from test_perception_stacked import _scans

from companion.perception.points import ScanPoints, _ColumnScanPoints
from companion.perception.segmentation import Measurement, measurement_rows
from companion.perception.tracker import Tracker


def test_rows_of_objects_hold_their_fields() -> None:
    ms = next(ms for ms, _, _ in _scans(3, True, 12) if len(ms) >= 2)
    objs = list(ms)
    bare = Measurement(
        objs[0].time_s, objs[0].center_ned_m, objs[0].horizontal_cov_m2, objs[0].radius_m,
        objs[0].n_points, objs[0].scanner, objs[0].range_m, objs[0].down_min_m,
        objs[0].down_max_m,
    )  # fmt: skip
    given = [bare, *objs]
    seg, occ, per_return, ne_off, uv_off = measurement_rows(given)
    assert seg.shape == (len(given), 29) and occ.shape == (len(given),)
    for j, m in enumerate(given):
        has = m.near_point_ned_m is not None and m.los_ned is not None
        near = m.near_point_ned_m if has else m.center_ned_m
        los = m.los_ned[0:2] if has and m.los_ned is not None else np.zeros(2)
        normal = m.plane_normal_ned if m.plane_normal_ned is not None else np.zeros(3)
        assert seg[j, 22] == m.time_s and seg[j, 23] == m.radius_m
        assert seg[j, 26] == m.down_min_m and seg[j, 27] == m.down_max_m
        np.testing.assert_array_equal(seg[j, 28], m.inplane_var_m2)  # (NaN without one)
        assert bool(occ[j]) == m.occluded
        np.testing.assert_array_equal(seg[j, 0:3], m.center_ned_m)
        np.testing.assert_array_equal(seg[j, 12:15], near)
        np.testing.assert_array_equal(seg[j, 9:11], los)
        np.testing.assert_array_equal(seg[j, 15:18], normal)
        np.testing.assert_array_equal(seg[j, 18:22].reshape(2, 2), m.horizontal_cov_m2)
        for which, offsets, pts in ((0, ne_off, m.points_ne_m), (1, uv_off, m.points_uv_m)):
            got = per_return[which, offsets[j] : offsets[j + 1]]
            want = np.zeros((0, 2)) if pts is None else np.asarray(pts)[:, 0:2]
            np.testing.assert_array_equal(got, want)
    assert ne_off[0] == 0 and ne_off[1] == 0  # (the bare one has no returns)
    # segment_scan's own rows are handed over as they are
    assert measurement_rows(ms) is ms.rows
    empty = measurement_rows(())
    assert empty[0].shape == (0, 29) and empty[3].tolist() == [0] and empty[2].shape[1] == 0


@pytest.mark.parametrize("nod", [False, True])
def test_plain_scan_points_decide_as_the_column_ones(nod: bool) -> None:
    a, b = Tracker(), Tracker()
    paired = 0
    for ms, points, _ in _scans(7, nod, 40):
        assert type(points) is _ColumnScanPoints
        np.testing.assert_array_equal(points.R_ned_from_scanner_mid, points.mid_rows[0:3])
        np.testing.assert_array_equal(points.origin_mid_ned_m, points.mid_rows[3])
        plain = pickle.loads(pickle.dumps(points))  # (a plain ScanPoints of the same values)
        assert type(plain) is ScanPoints
        flat = a.process_flat(ms, points)
        pairs = b.process(list(ms), plain)
        assert pairs == list(zip(flat[0::2], flat[1::2], strict=True))
        paired += len(pairs)
        for ta, tb in zip(a.tracks, b.tracks, strict=True):
            np.testing.assert_array_equal(ta.x, tb.x)
            np.testing.assert_array_equal(ta.P, tb.P)
    assert paired > 40
