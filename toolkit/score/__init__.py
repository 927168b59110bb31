"""Scoring change maps: average precision at the cell, region and point level, and bootstrap intervals."""

from toolkit.core.exports import lazy_attributes

_PUBLIC = {
    "average_precision": "toolkit.score.ap",
    "interpolated_ap": "toolkit.score.ap",
    "precision_recall_curve": "toolkit.score.ap",
    "CellScores": "toolkit.score.metrics",
    "cell_level": "toolkit.score.metrics",
    "RegionScores": "toolkit.score.metrics",
    "region_level": "toolkit.score.metrics",
    "agreement": "toolkit.score.metrics",
    "oracle_scores": "toolkit.score.metrics",
    "random_scores": "toolkit.score.metrics",
    "resample": "toolkit.score.metrics",
    "PointScores": "toolkit.score.points",
    "point_level": "toolkit.score.points",
    "Interval": "toolkit.score.bootstrap",
    "paired_bootstrap": "toolkit.score.bootstrap",
}
__all__ = list(_PUBLIC)
__getattr__, __dir__ = lazy_attributes(__name__, _PUBLIC)
