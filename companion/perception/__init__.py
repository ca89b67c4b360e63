"""Perception: LMS291 scans -> 3D points -> obstacle measurements -> tracks -> snapshots.

Data flow (each stage a pure function or a plain object; no I/O, no clock):

- :mod:`.timing` ``BeamTimingModel``: each beam's time (scan end = received - wire - latency).
- :mod:`.mount` ``ScannerMount`` + tilt source (``FixedTilt``, ``ProfileTilt``, ``EncoderTilt``).
- :mod:`.points` ``scan_to_points``: body FRD and local NED points, vectorised over the scan.
- :mod:`.segmentation` ``segment_scan``: ground removal, segments, centre + radius measurements;
  ``points_and_measurements``: both stages in one compiled call (a fixed tilt and the daemon's
  pose window; otherwise the two functions), as ``process_scan`` runs them.
- :mod:`.tracker` ``Tracker``: CV Kalman filters, Mahalanobis gating, optimal association
  (:mod:`.assignment`), M-of-N confirmation, coasting and deletion.
- :mod:`.pipeline` ``Perception``: ``process_scan(scan, poses, scanner)`` and
  ``snapshot(now_s, poses) -> PerceptionSnapshot`` (:mod:`.snapshot`), OK or UNKNOWN + reason;
  its tracks stacked (``StackedTracks``), TrackEstimate objects built when first read.
- :mod:`.config`: ``perception_config_from_mapping``, ``mount_from_mapping`` (TOML tables).
"""

from .config import mount_from_mapping, perception_config_from_mapping
from .mount import EncoderTilt, FixedTilt, ProfileTilt, ScannerMount, TiltSource
from .pipeline import Perception, PerceptionConfig, ScanResult
from .segmentation import Measurement, SegmentationConfig
from .snapshot import PerceptionSnapshot, PerceptionStatus, StackedTracks, TrackEstimate
from .timing import BeamTimingModel
from .tracker import Track, Tracker, TrackerConfig, TrackStatus

__all__ = [
    "BeamTimingModel",
    "EncoderTilt",
    "FixedTilt",
    "Measurement",
    "Perception",
    "PerceptionConfig",
    "PerceptionSnapshot",
    "PerceptionStatus",
    "ProfileTilt",
    "ScanResult",
    "ScannerMount",
    "SegmentationConfig",
    "StackedTracks",
    "TiltSource",
    "Track",
    "TrackEstimate",
    "TrackStatus",
    "Tracker",
    "TrackerConfig",
    "mount_from_mapping",
    "perception_config_from_mapping",
]
