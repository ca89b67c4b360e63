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

from companion.jit import kernel
from drivers.lms2xx.constants import UNIT_SCALE_M, special_values
from drivers.lms2xx.measured import encode_range_words, max_valid_raw
from drivers.lms2xx.scan import SpecialValue
from sitl_mock.world import RayHits

DATASHEET_SIGMA_M = {"mm": 0.010, "cm": 0.010}
DATASHEET_SYSTEMATIC_M = {"mm": 0.035, "cm": 0.050}
REACH_AT_10_PERCENT_M = 30.0
_MEASURED, _NO_ECHO = int(SpecialValue.MEASURED), int(SpecialValue.NO_ECHO)  # enum lookups are slow
_NONE = np.zeros(0)  # no noise / no dropouts (the kernel does not read it)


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
        # sim --fast): the same draws (normal, then the dropouts) and the same rounding.
        no_echo, above, top = raws
        n = hits.ranges_m.shape[0]
        sigma = DATASHEET_SIGMA_M[unit] if self.sigma_m is None else self.sigma_m
        noise = np.asarray(self.rng.normal(0.0, sigma, n)) if self.noise else _NONE
        drop = np.asarray(self.rng.random(n)) if self.dropout_rate > 0.0 else _NONE
        out = np.empty(n, dtype=np.uint16)
        _words_kernel(
            hits.ranges_m,
            hits.reflectivity,
            noise,
            self.bias_m(unit),
            drop,
            self.dropout_rate,
            self.max_range_m,
            UNIT_SCALE_M[unit],
            no_echo,
            above,
            top,
            out,
        )
        return out


@kernel(
    "void(float64[:], float64[:], float64[:], float64, float64[:], float64, float64, float64, "
    "int64, int64, int64, uint16[:])"
)
def _words_kernel(
    range_m: NDArray[np.float64],
    reflectivity: NDArray[np.float64],
    noise_m: NDArray[np.float64],
    bias_m: float,
    dropout_u: NDArray[np.float64],
    dropout_rate: float,
    max_range_m: float,
    unit_m: float,
    no_echo_raw: int,
    above_raw: int,
    top_raw: int,
    out_words: NDArray[np.uint16],
) -> None:
    """B0h value words from true ranges (m): an echo where the range is finite and within the
    reach (:func:`reach_m`), then range + bias + noise (``noise_m`` empty: no noise), a dropout
    where ``dropout_u < dropout_rate`` (``dropout_u`` empty: none), rounded half-even to the
    unit ``unit_m``; past ``top_raw``: ``above_raw``; no echo: ``no_echo_raw``."""
    noisy = noise_m.shape[0] > 0
    drops = dropout_u.shape[0] > 0
    for i in range(range_m.shape[0]):
        r = range_m[i]
        reach = min(REACH_AT_10_PERCENT_M * np.sqrt(max(reflectivity[i], 0.0) / 0.1), max_range_m)
        echo = np.isfinite(r) and r <= reach
        if drops and not dropout_u[i] >= dropout_rate:
            echo = False
        if not echo:
            out_words[i] = no_echo_raw
            continue
        if noisy:
            r = r + bias_m + noise_m[i]
        raw = np.rint(max(r, 0.0) / unit_m)
        out_words[i] = above_raw if raw > top_raw else int(raw)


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
