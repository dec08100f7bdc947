"""Online tracking-by-detection whose association uses MS-DoAS with motion cues (Sec. 6.3).

Built from parts, as ByteTrack's tracker is:

* :mod:`~msdoas.tracking.kalman` the constant-velocity Kalman filter and its gate;
* :mod:`~msdoas.tracking.matching` the first stage's cost, settled pairs, the assignment;
* :mod:`~msdoas.tracking.state` the track state, one row of arrays per track;
* :mod:`~msdoas.tracking.variants` the variants and what each needs (features, a head);
* :mod:`~msdoas.tracking.appearance` the variants as strategies (``MotionOnly``,
  ``SingleShot``, ``MultiShot``) and :mod:`~msdoas.tracking.head_inference`, the head's fast
  per-frame path;
* :mod:`~msdoas.tracking.settings` :class:`TrackerSettings`, one job's settings;
* :mod:`~msdoas.tracking.tracker` :class:`Tracker`, one frame per call: its ``step`` is the
  one numbered list of the tracker's steps, which the README and docs refer to;
* :mod:`~msdoas.tracking.interpolation` the offline variant (a track file's short gaps
  filled);
* :mod:`~msdoas.tracking.run` the stage entry :func:`track_sequence` (one sequence folder
  to a MOTChallenge results file).
"""
