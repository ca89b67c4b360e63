"""The LMS291's range measurement: true ranges in, B0h value words out, with the sensor's errors.

Per the LMS291 technical description (as summarised for this project): statistical error about
10 mm (1 sigma), systematic error up to +-35 mm in mm mode and +-50 mm in cm mode; resolution 1 mm
or 1 cm (values are rounded to the unit). Reach: 80 m in cm mode for bright targets, about 30 m
at 10 % reflectivity; the echo power of an extended target falls as reflectivity / range^2, so
the reach scales with sqrt(reflectivity): reach = 30 m * sqrt(rho / 0.1), at most the world's
maximum range. Beyond the reach (or nothing hit): no echo (0x1FFF in the 8/80 m modes). An echo
beyond what the value width can carry (8.18 m in mm mode) is the "above maximum range" code
(0x1FF7). A configured share of beams drops out (no echo) at random. Every draw comes from the
injected, seeded numpy Generator.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache

import numpy as np
from numpy.typing import NDArray

from drivers.lms2xx.constants import UNIT_SCALE_M, special_values
from drivers.lms2xx.measured import encode_range_words, max_valid_raw
from drivers.lms2xx.scan import SpecialValue
from sitl_mock.world import RayHits

DATASHEET_SIGMA_M = {"mm": 0.010, "cm": 0.010}
DATASHEET_SYSTEMATIC_M = {"mm": 0.035, "cm": 0.050}
REACH_AT_10_PERCENT_M = 30.0
_MEASURED, _NO_ECHO = int(SpecialValue.MEASURED), int(SpecialValue.NO_ECHO)  # enum lookups are slow


def reach_m(reflectivity: NDArray[np.float64], max_range_m: float) -> NDArray[np.float64]:
    """How far the sensor sees a surface of the given reflectivity (0..1)."""
    out: NDArray[np.float64] = np.minimum(
        REACH_AT_10_PERCENT_M * np.sqrt(np.maximum(reflectivity, 0.0) / 0.1), max_range_m
    )
    return out


@dataclass(slots=True)
class SensorModel:
    """Noise, bias, reach and dropouts of one emulated LMS291.

    ``sigma_m`` / ``systematic_m`` of None take the datasheet value of the unit in use. The bias
    is drawn once per sensor, uniformly within +-systematic (it is the same on every scan).
    """

    rng: np.random.Generator
    sigma_m: float | None = None
    systematic_m: float | None = None
    dropout_rate: float = 0.0
    max_range_m: float = 80.0
    noise: bool = True
    _bias_unit: float = field(init=False)

    def __post_init__(self) -> None:
        self._bias_unit = float(self.rng.uniform(-1.0, 1.0))

    def bias_m(self, unit: str) -> float:
        sys_m = DATASHEET_SYSTEMATIC_M[unit] if self.systematic_m is None else self.systematic_m
        return self._bias_unit * sys_m if self.noise else 0.0

    def measure_m(self, hits: RayHits, unit: str) -> tuple[NDArray[np.float64], NDArray[np.uint8]]:
        """Measured ranges (NaN where no echo) and SpecialValue codes, before unit rounding."""
        n = hits.ranges_m.shape[0]
        sigma = DATASHEET_SIGMA_M[unit] if self.sigma_m is None else self.sigma_m
        r = hits.ranges_m.copy()
        echo = np.isfinite(r) & (r <= reach_m(hits.reflectivity, self.max_range_m))
        if self.noise:
            r = r + self.bias_m(unit) + self.rng.normal(0.0, sigma, n)
        if self.dropout_rate > 0.0:
            echo &= self.rng.random(n) >= self.dropout_rate
        codes = np.where(echo, _MEASURED, _NO_ECHO).astype(np.uint8)
        r = np.where(echo, np.maximum(r, 0.0), np.nan)
        return r, codes

    def words(self, hits: RayHits, unit: str, measuring_mode: int) -> NDArray[np.uint16]:
        """B0h value words for one scan's hits (rounded to the unit, specials encoded)."""
        raws = _special_raws(measuring_mode)
        if raws is None or unit not in UNIT_SCALE_M:
            r, codes = self.measure_m(hits, unit)
            return encode_range_words(r, codes, unit=unit, measuring_mode=measuring_mode)
        # What encode_range_words makes of measure_m's output, in one pass (once per scan in
        # sim --fast): the same draws and the same rounding, no echo -> NO_ECHO, a range past
        # the largest value -> ABOVE_MAX_RANGE.
        no_echo, above, top = raws
        n = hits.ranges_m.shape[0]
        sigma = DATASHEET_SIGMA_M[unit] if self.sigma_m is None else self.sigma_m
        r = hits.ranges_m
        echo = np.isfinite(r) & (r <= reach_m(hits.reflectivity, self.max_range_m))
        if self.noise:
            r = r + self.bias_m(unit) + self.rng.normal(0.0, sigma, n)
        if self.dropout_rate > 0.0:
            echo &= self.rng.random(n) >= self.dropout_rate
        with np.errstate(invalid="ignore"):  # inf/NaN where there is no echo: not selected
            raw_f = np.rint(np.maximum(r, 0.0) / UNIT_SCALE_M[unit])
            words = np.where(echo, np.where(raw_f > top, above, raw_f), no_echo)
        out: NDArray[np.uint16] = words.astype(np.uint16)
        return out


@cache
def _special_raws(measuring_mode: int) -> tuple[int, int, int] | None:
    """(NO_ECHO raw value, ABOVE_MAX_RANGE raw value, largest range value) of a measuring
    mode, or None when it has no such special values (encode_range_words saturates then)."""
    raw_of = {code: raw for raw, code in special_values(measuring_mode).items()}
    no_echo = raw_of.get(SpecialValue.NO_ECHO)
    above = raw_of.get(SpecialValue.ABOVE_MAX_RANGE)
    if no_echo is None or above is None:
        return None
    return int(no_echo), int(above), max_valid_raw(measuring_mode)
