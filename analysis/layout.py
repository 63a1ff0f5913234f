"""Every figure's text inside its canvas: titles and legend labels wrapped to their width, and
the figure made taller for what still sticks out at the top or bottom.

Constrained layout makes room for titles and legends but cannot narrow them: a suptitle wider than a
one-panel figure, or a long panel title, runs off both edges. ``fit_text`` measures each text after a
draw and wraps (or re-flows) what sticks out, then draws again, until everything fits.
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.legend import Legend
from matplotlib.text import Text

_PASSES = 8
_SLACK_PX = 1.0
_MARGIN = 0.02
"""Of the figure's width, kept free at each side: text widths do not scale exactly with the dpi (hinting), and
a PDF is laid out at 72 dpi."""


def new_figure(width: float, height: float) -> Figure:
    """A constrained-layout Figure with an Agg canvas (so it can be drawn and measured without pyplot)."""
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def fit_text(fig: Figure) -> None:
    """Wrap titles and re-flow legends until each lies inside the figure (or a text cannot shrink further)."""
    if not isinstance(fig.canvas, FigureCanvasAgg):  # a plain Figure(): give it a canvas that can measure
        FigureCanvasAgg(fig)
    for _ in range(_PASSES):
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        changed = False
        for text, room in _titles(fig):
            changed |= _wrap_to(text, room, renderer)
        for legend in _legends(fig):
            changed |= _reflow(legend, _usable(fig), renderer)
        changed = changed or _grow_to_fit(fig, renderer)
        if not changed:
            return


def _grow_to_fit(fig: Figure, renderer) -> bool:
    """Make the figure taller by what its titles and legends stick out at the top or bottom (a legend of
    many entries, a title wrapped to several lines)."""
    extents = [t.get_window_extent(renderer) for t, _ in _titles(fig)]
    extents += [legend.get_window_extent(renderer) for legend in _legends(fig)]
    over = max([0.0] + [fig.bbox.y0 - e.y0 for e in extents] + [e.y1 - fig.bbox.y1 for e in extents])
    if over <= _SLACK_PX:
        return False
    width, height = fig.get_size_inches()
    fig.set_size_inches(width, height + (over + 4 * _SLACK_PX) / fig.dpi)
    return True


def _titles(fig: Figure) -> list[tuple[Text, float]]:
    """(text, the width it may take in pixels): the suptitle the figure's, a panel title its panel's."""
    width = _usable(fig)
    found = [(fig._suptitle, width)] if fig._suptitle is not None else []
    for ax in fig.get_axes():
        if not ax.get_visible():
            continue
        for title in (ax.title, ax._left_title, ax._right_title):
            if title.get_text():
                found.append((title, min(width, max(ax.bbox.width, 0.3 * width))))
    return found


def _legends(fig: Figure) -> list[Legend]:
    return [*fig.legends, *(ax.get_legend() for ax in fig.get_axes() if ax.get_legend() is not None)]


def _usable(fig: Figure) -> float:
    return fig.bbox.width * (1 - 2 * _MARGIN)


def _inside_horizontally(extent, fig: Figure) -> bool:
    margin = _MARGIN * fig.bbox.width
    return extent.x0 >= fig.bbox.x0 + margin - _SLACK_PX and extent.x1 <= fig.bbox.x1 - margin + _SLACK_PX


def _wrap_to(text: Text, room: float, renderer) -> bool:
    """Re-wrap ``text`` to about ``room`` pixels if it is wider, or sticks out at a side of the figure."""
    extent = text.get_window_extent(renderer)
    if extent.width <= room and _inside_horizontally(extent, text.figure):
        return False
    content = " ".join(text.get_text().split())
    longest = max(len(line) for line in text.get_text().splitlines())
    chars = max(8, int(longest * 0.92 * min(room / max(extent.width, 1.0), 1.0)))
    wrapped = textwrap.fill(content, width=chars, break_long_words=False, break_on_hyphens=False)  # Ours+DARC whole
    if wrapped == text.get_text():
        return False
    text.set_text(wrapped)
    return True


def figure_legend(fig: Figure, handles: Sequence, labels: Sequence[str], max_cols: int = 3, **kwargs) -> Legend:
    """A legend below the panels with as many columns (up to ``max_cols``) as fit the figure's width."""
    for ncols in range(min(max_cols, len(labels)), 0, -1):
        legend = fig.legend(handles, labels, loc="outside lower center", ncols=ncols, **kwargs)
        fig.canvas.draw()
        if ncols == 1 or legend.get_window_extent(fig.canvas.get_renderer()).width <= _usable(fig):
            return legend
        legend.remove()
    raise AssertionError("unreachable: one column is always kept")


def _reflow(legend: Legend, width: float, renderer) -> bool:
    """Wrapped labels for a legend wider than the figure."""
    extent = legend.get_window_extent(renderer)
    if extent.width <= width and _inside_horizontally(extent, legend.figure):
        return False
    texts = legend.get_texts()
    overhead = extent.width - max(t.get_window_extent(renderer).width for t in texts)  # handles and padding
    changed = False
    for text in texts:
        changed |= _wrap_to(text, width - overhead, renderer)
    return changed
