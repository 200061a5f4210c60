"""PNG figures: the layout of a design (:mod:`.layout`) and simulated runs (:mod:`.simulation`).

Matplotlib is imported on first use on the Agg backend; every figure is written
atomically with :func:`save_figure`.
"""

from .layout import draw_layout, plot_layout, pyplot, save_figure
from .simulation import plot_run, plot_runs

__all__ = ["draw_layout", "plot_layout", "plot_run", "plot_runs", "pyplot", "save_figure"]
