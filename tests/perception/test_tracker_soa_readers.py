"""What readers of Track (tests, tools, plots) may do with it now that its state is a row of
the tracker's stacked arrays: copy one with the deques it hands out, hold its arrays across a
deletion, and not be fooled by a mutation that would be lost."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from companion.perception.tracker import Track, Tracker, TrackStatus


def _confirmed(i: int, last_update_s: float) -> Track:
    return Track(i, np.full(6, float(i)), np.eye(6), 0.0, 0.0, last_update_s, TrackStatus.CONFIRMED)


def test_a_track_made_from_another_tracks_radii_and_opportunities() -> None:
    tr = Track(1, np.zeros(6), np.eye(6), 0.0, 0.0, 0.0, radii=deque([(0.0, 0.5), (0.1, 0.7)]))
    copy = Track(2, tr.x, tr.P, 0.0, 0.0, 0.0, opportunities=tr.opportunities, radii=tr.radii)
    assert copy.radii == ((0.0, 0.5), (0.1, 0.7))
    assert copy.radius_m() == 0.7


def test_an_array_held_from_a_track_keeps_that_tracks_state_across_a_deletion() -> None:
    tk = Tracker()
    tk.tracks = [_confirmed(0, 0.0), _confirmed(1, 10.0), _confirmed(2, 10.0)]
    tk.prune(0.0)  # (all kept: the tracks taken into the rows)
    held_x, held_P = tk.tracks[1].x, tk.tracks[1].P
    tk.prune(10.0)  # track 0 is past delete_after_s: deleted, the rows compacted
    assert [t.track_id for t in tk.tracks] == [1, 2]
    assert held_x.tolist() == [1.0] * 6  # (not track 2's row, which moved into its place)
    assert tk.tracks[0].x.tolist() == [1.0] * 6 and tk.tracks[1].x.tolist() == [2.0] * 6
    np.testing.assert_array_equal(held_P, np.eye(6))


def test_the_bookkeeping_a_track_hands_out_is_a_copy_that_refuses_changes() -> None:
    tr = Track(1, np.zeros(6), np.eye(6), 0.0, 0.0, 0.0, opportunities=[True, False])
    assert tr.opportunities == (True, False)
    with pytest.raises(AttributeError):
        tr.opportunities.append(True)  # type: ignore[attr-defined]
    tr.add_radius(0.0, 0.4, 1.0)
    with pytest.raises(AttributeError):
        tr.radii.append((0.1, 9.0))  # type: ignore[attr-defined]
    assert tr.radius_m() == 0.4


def test_confirmed_s_is_set_and_cleared_by_hand() -> None:
    tr = Track(1, np.zeros(6), np.eye(6), 0.0, 0.0, 0.0)
    assert tr.confirmed_s is None
    tr.confirmed_s = 2.5
    assert tr.confirmed_s == 2.5
    tr.confirmed_s = None
    assert tr.confirmed_s is None
