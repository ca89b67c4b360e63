"""The mock LMS291's one-pass word encoder equals measure_m + encode_range_words exactly.

``SensorModel.words`` runs once per scan in sim --fast; it must give the same words from the
same random draws (and leave the generator where the two-step path leaves it), for every
measuring mode and unit, with noise, dropouts, no echoes and ranges past the largest value.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.errors import LocalUsageError
from drivers.lms2xx.constants import MEASURING_MODES
from drivers.lms2xx.measured import encode_range_words
from sitl_mock.lms291.sensor_model import SensorModel
from sitl_mock.world import RayHits

pytestmark = pytest.mark.timeout(60)


def _hits(ranges_m: list[float], refl: list[float]) -> RayHits:
    r = np.array(ranges_m, dtype=np.float64)
    return RayHits(
        ranges_m=r,
        object_index=np.where(np.isfinite(r), 0, -1).astype(np.int64),
        reflectivity=np.array(refl, dtype=np.float64),
    )


def _two_step(m: SensorModel, hits: RayHits, unit: str, mode: int) -> np.ndarray:
    r, codes = m.measure_m(hits, unit)
    return encode_range_words(r, codes, unit=unit, measuring_mode=mode)


_range = st.one_of(
    st.floats(0.0, 120.0),  # past 81.83 m (cm) and 8.18 m (mm): ABOVE_MAX_RANGE or no echo
    st.just(float("inf")),
    st.just(0.0),
    st.floats(0.0, 0.02),  # noise can take it below 0: clamped to 0
)


@settings(max_examples=150, deadline=None)
@given(
    pairs=st.lists(st.tuples(_range, st.floats(0.0, 1.0)), min_size=1, max_size=60),
    unit=st.sampled_from(["cm", "mm"]),
    mode=st.sampled_from(sorted(MEASURING_MODES)),
    noise=st.booleans(),
    dropout=st.sampled_from([0.0, 0.1, 0.5]),
    seed=st.integers(0, 2**32 - 1),
)
def test_words_equal_the_two_step_path(
    pairs: list[tuple[float, float]], unit: str, mode: int, noise: bool, dropout: float, seed: int
) -> None:
    hits = _hits([p[0] for p in pairs], [p[1] for p in pairs])
    fast = SensorModel(np.random.default_rng(seed), noise=noise, dropout_rate=dropout)
    slow = SensorModel(np.random.default_rng(seed), noise=noise, dropout_rate=dropout)
    try:
        want = _two_step(slow, hits, unit, mode)
    except LocalUsageError:
        # modes without a no-echo value (0Fh, 3Fh) cannot encode a missing echo: same refusal
        with pytest.raises(LocalUsageError):
            fast.words(hits, unit, mode)
        return
    got = fast.words(hits, unit, mode)
    assert got.dtype == want.dtype == np.uint16
    assert np.array_equal(got, want)
    # the same draws were taken: both generators are at the same place
    assert fast.rng.random() == slow.rng.random()


def test_words_cover_no_echo_and_above_max_range() -> None:
    m = SensorModel(np.random.default_rng(3), noise=False)
    hits = _hits([5.0, float("inf"), 8.5, 100.0], [1.0, 1.0, 1.0, 1.0])
    words = m.words(hits, "mm", 0x00)  # 8 m mode: 8.5 m is past the largest value
    assert np.array_equal(words, _two_step(m, hits, "mm", 0x00))
    assert words[0] == 5000
    assert words[1] == 0x1FFF  # no echo
    assert words[2] == 0x1FF7  # above the maximum range
    assert words[3] == 0x1FFF  # beyond the reach (and the world's range): no echo


def test_bad_unit_refused_as_before() -> None:
    m = SensorModel(np.random.default_rng(0), noise=False)
    with pytest.raises(KeyError):
        _two_step(m, _hits([1.0], [1.0]), "m", 0x00)
    with pytest.raises(KeyError):
        m.words(_hits([1.0], [1.0]), "m", 0x00)
