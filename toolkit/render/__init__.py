"""Figures and the self-contained HTML report."""

from toolkit.core.exports import lazy_attributes

_PUBLIC = {
    "plot_change_examples": "toolkit.render.plotting",
    "plot_pr_curves": "toolkit.render.plotting",
    "Report": "toolkit.render.report",
    "write_report": "toolkit.render.report",
}
__all__ = list(_PUBLIC)
__getattr__, __dir__ = lazy_attributes(__name__, _PUBLIC)
