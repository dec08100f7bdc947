"""Online tracking-by-detection whose association uses MS-DoAS with motion cues (Sec. 6.3).

Built from parts, as ByteTrack's tracker is:

* :mod:`~msdoas.tracking.kalman` the constant-velocity Kalman filter and its gate;
* :mod:`~msdoas.tracking.matching` the first stage's cost, settled pairs, the assignment;
* :mod:`~msdoas.tracking.state` the track state, one row of arrays per track;
* :mod:`~msdoas.tracking.appearance` the variants as strategies (``MotionOnly``,
  ``SingleShot``, ``MultiShot``) and :mod:`~msdoas.tracking.head_inference`, the head's fast
  per-frame path;
* :mod:`~msdoas.tracking.tracker` :class:`Tracker`, whose ``update`` reads as steps:

  1. predict every track with its Kalman filter;
  2. first stage: tracks against detections with ``score >= high_score``, cost
     ``appearance_weight * (1 - A) + (1 - appearance_weight) * (1 - IoU)`` with A the
     strategy's DoAS; pairs outside the Kalman gate (chi-square 95%, 4 dof) or with IoU
     below ``min_iou`` are forbidden, a match needs ``cost <= max_cost``; pairs whose match
     the motion term alone decides are not scored (:func:`matching.settled_pairs`);
  3. second stage: tracks left over against the low-score detections
     (``low_score <= score < high_score``) by IoU alone (``iou_threshold``), as ByteTrack;
  4. Kalman-correct the matched tracks, the strategy remembers their detections;
  5. unmatched high-score detections start tentative tracks, confirmed after ``min_hits``
     consecutive matches and removed after ``max_age`` frames without one.

* :mod:`~msdoas.tracking.run` the stage entry :func:`track_sequence` (one sequence folder
  to a MOTChallenge results file).
"""

from msdoas.tracking.appearance import VARIANTS, make_appearance

__all__ = ["VARIANTS", "Tracker", "TrackerSettings", "make_appearance", "track_sequence"]


def __getattr__(name: str):
    """``Tracker``, ``TrackerSettings`` and ``track_sequence`` on first use: the CLI reads
    :data:`VARIANTS` without importing SciPy."""
    if name in ("Tracker", "TrackerSettings"):
        from msdoas.tracking import tracker
        return getattr(tracker, name)
    if name == "track_sequence":
        from msdoas.tracking.run import track_sequence
        return track_sequence
    raise AttributeError(f"module 'msdoas.tracking' has no attribute {name!r}")
