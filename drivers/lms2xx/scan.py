"""The scan a client hands to perception: arrays, not Python ints.

This is the contract between the driver and everything above it. Beam angles follow the sensor's
own frame: the mirror turns right to left, 0 rad is the sensor's right, pi/2 straight ahead, pi its
left (see PROTOCOL.md, "Angles").
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

MIRROR_PERIOD_S = 1.0 / 75.0
"""One mirror turn (75 Hz, 13.32 ms): a full 180-degree scan sweeps in half of it."""


def streaming_interval_s(baud: int, angle_deg: int, resolution_cdeg: int) -> float:
    """The shortest time between two streamed scans (B0h telegrams) at ``baud``.

    A scan takes ``100 // resolution_cdeg`` mirror turns (its beams interleaved over them), and
    its telegram (2 bytes a value plus 10 of frame: STX, address, length, command, count, status,
    CRC) 10 bits a byte on the 8N1 line; the sensor skips the scans the line has no time for.
    180 deg / 0.5 deg: 0.76 s at 9600, 0.19 s at 38400, 26.7 ms (two turns) at 500 kBd.
    """
    values = angle_deg * 100 // resolution_cdeg + 1
    line_s = (2 * values + 10) * 10 / baud
    return max(max(1, 100 // resolution_cdeg) * MIRROR_PERIOD_S, line_s)


class SpecialValue(IntEnum):
    """Named special values of a measured-value word; 0 (MEASURED) means a real range."""

    MEASURED = 0
    NO_ECHO = 1  # 0x1FFF / 0x3FFF / 32767: no echo, value not valid
    DAZZLED = 2  # 8190 / 0x3FFE / 32766
    OPERATION_OVERFLOW = 3  # 8189 / 0x3FFD / 32765
    SNR_TOO_SMALL = 4  # 8187 / 0x3FFB / 32763
    CHANNEL1_ERROR = 5  # 8186 / 0x3FFA / 32762
    ABOVE_MAX_RANGE = 6  # 8183 / 0x3FF7 / 32759


@dataclass(frozen=True, slots=True)
class Scan:
    """One complete measured-values telegram (B0h) with its arrival time.

    ``ranges_m`` is NaN wherever ``codes`` is not MEASURED, so that no special value can be taken
    for a distance by accident.
    """

    ranges_m: NDArray[np.float64]
    codes: NDArray[np.uint8]
    angles_rad: NDArray[np.float64]
    unit: str  # "mm" or "cm": the unit the sensor reported in the count word
    status: int  # the reply's status byte
    received_s: float  # monotonic (or simulated) time at which the telegram's last byte arrived
    partial_scan: int = 0  # 0..3 for interlaced scans (x.00, .25, .50, .75)
    interlaced: bool = False
    scan_index: int | None = None  # real-time indices, when configuration block C bit 1 is set
    telegram_index: int | None = None

    @property
    def valid(self) -> NDArray[np.bool_]:
        valid: NDArray[np.bool_] = self.codes == SpecialValue.MEASURED
        return valid


# -- geometry convention shared by the mock scanner (which ray-casts) and perception (which inverts)
#
# Scanner frame S: x through the 90-degree beam (straight ahead), y to the sensor's right, z down
# (an FRD-like frame; the scan plane is S's x-y plane). A beam at angle a (0 = right, pi/2 ahead,
# pi = left, PROTOCOL.md) points along  d_S(a) = [sin a, cos a, 0].
# A nodding mount tilts S about its own y axis by tilt angle t (positive = beams ahead go up, i.e.
# towards -z, like a positive pitch): R_tilt(t) = R_y(t). The mount's fixed orientation is a
# roll/pitch/yaw (ZYX) rotation R_mount from S-at-zero-tilt into the body FRD frame, its position
# p_mount_body_m in body FRD. A return of range r is then, in body FRD:
#     p_body = p_mount_body_m + R_mount @ R_y(t) @ (r * d_S(a))
# and in local NED: p_ned = p_vehicle_ned + R_ned_from_body(roll, pitch, yaw) @ p_body.


def beam_directions_scanner(angles_rad: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit beam directions in the scanner frame S, shape (N, 3), for beam angles in radians."""
    out = np.zeros((angles_rad.shape[0], 3))
    out[:, 0] = np.sin(angles_rad)
    out[:, 1] = np.cos(angles_rad)
    return out
