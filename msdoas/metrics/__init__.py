"""MOTChallenge tracking metrics (paper Table 4), counted as the devkit and TrackEval count them.

* :mod:`msdoas.metrics.preprocessing`: the official MOT17 preprocessing (distractors dropped).
* :mod:`msdoas.metrics.scoring`: TrackEval's CLEAR, Identity and HOTA; the mot-metrics stage.
* :mod:`msdoas.metrics.export`: Markdown tables, the variants' comparison, TrackEval's layout.
"""
