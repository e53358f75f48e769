"""One description of a figure, drawn twice: a PNG (matplotlib) and an interactive page (plotly).

A figure function in ``plots.py`` returns a ``FigureSpec`` holding the very arrays it plots; the
two renderers here only draw them. Tests read the arrays back from the spec (and from the drawn
figures), so what a picture shows is checked against what the run holds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from spreadlab.common.files import atomic_write

PALETTE = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd",
    "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
)  # fmt: skip
"""Matplotlib's tab10: agent i (or group i) is always PALETTE[i % 10]."""


def color(i: int) -> str:
    return PALETTE[i % len(PALETTE)]


@dataclass
class Trace:
    """One drawn series. ``kind``: line, band (between ``y`` and ``y_high``), scatter, bar, heatmap
    (``z`` over the ``x`` and ``y`` bin edges)."""

    kind: str
    x: np.ndarray
    y: np.ndarray
    name: str = ""
    color: str | None = None
    y_high: np.ndarray | None = None
    z: np.ndarray | None = None
    marker: str = "o"
    width: float = 1.5
    opacity: float = 1.0
    legend: bool = True


@dataclass
class Panel:
    traces: list[Trace] = field(default_factory=list)
    title: str = ""
    xlabel: str = ""
    ylabel: str = ""
    equal_aspect: bool = False
    xlim: tuple[float, float] | None = None
    ylim: tuple[float, float] | None = None
    log: bool = False
    """Both axes logarithmic (for costs growing as a power of N)."""


@dataclass
class FigureSpec:
    name: str
    """File stem: ``<name>.png`` and ``<name>.html``."""
    title: str
    panels: list[Panel]
    cols: int = 1
    caption: str = ""
    """What the figure shows and on what scale (under the title in the report)."""

    @property
    def rows(self) -> int:
        return math.ceil(len(self.panels) / self.cols)


def to_matplotlib(spec: FigureSpec) -> Any:
    """A matplotlib Figure (Agg backend: no display needed)."""
    from matplotlib.figure import Figure

    width = 6.0 if spec.cols == 1 else 2.6 * spec.cols
    height = (4.0 if spec.cols == 1 else 2.6) * spec.rows
    fig = Figure(figsize=(width, height + 0.5), layout="constrained")
    axes = fig.subplots(spec.rows, spec.cols, squeeze=False).reshape(-1)
    for ax, panel in zip(axes, spec.panels, strict=False):
        for trace in panel.traces:
            _draw_matplotlib(ax, trace)
        small = spec.cols > 1
        ax.set_title(panel.title, fontsize=9 if small else 11)
        ax.set_xlabel(panel.xlabel, fontsize=7 if small else None)
        ax.set_ylabel(panel.ylabel, fontsize=8 if small else None)
        if panel.xlim:
            ax.set_xlim(*panel.xlim)
        if panel.ylim:
            ax.set_ylim(*panel.ylim)
        if panel.equal_aspect:
            ax.set_aspect("equal")
        if panel.log:
            ax.set_xscale("log"), ax.set_yscale("log")
        if any(t.name and t.legend for t in panel.traces) and spec.cols == 1:
            ax.legend(fontsize=8)
    for ax in axes[len(spec.panels) :]:
        ax.set_visible(False)
    if spec.cols > 1:  # one legend for the whole figure, below it (panels share their series)
        named: dict[str, Any] = {}
        for ax in axes:
            for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
                named.setdefault(label, handle)
        if named:
            # As many columns as fit the width (about 14 characters per inch at this size).
            fit = int(width * 14 // (max(map(len, named)) + 4))
            fig.legend(list(named.values()), list(named), loc="outside lower center",
                       ncols=max(1, min(4, len(named), fit)), fontsize=7)  # fmt: skip
    fig.suptitle(spec.title)
    return fig


def _draw_matplotlib(ax: Any, t: Trace) -> None:
    label = t.name if t.legend and t.name else None
    if t.kind == "line":
        ax.plot(t.x, t.y, color=t.color, lw=t.width, alpha=t.opacity, label=label)
    elif t.kind == "band":
        ax.fill_between(t.x, t.y, t.y_high, color=t.color, alpha=0.2 * t.opacity, lw=0)
    elif t.kind == "scatter":
        ax.scatter(t.x, t.y, color=t.color, marker=t.marker, s=30 * t.width, label=label, zorder=3)
    elif t.kind == "bar":
        ax.bar(t.x, t.y, color=t.color, width=t.width, alpha=t.opacity, label=label)
    elif t.kind == "heatmap":
        assert t.z is not None
        mesh = ax.pcolormesh(t.x, t.y, t.z.T, cmap="viridis", shading="flat")
        ax.figure.colorbar(mesh, ax=ax, label=t.name)
    else:
        raise ValueError(f"unknown trace kind {t.kind!r}")


def to_plotly(spec: FigureSpec) -> Any:
    """A plotly Figure with the same panels and series."""
    from plotly.subplots import make_subplots

    fig = make_subplots(
        rows=spec.rows,
        cols=spec.cols,
        subplot_titles=[p.title for p in spec.panels],
        horizontal_spacing=0.08 if spec.cols > 1 else 0.2,
        vertical_spacing=min(0.3 / max(spec.rows - 1, 1), 0.12) if spec.rows > 1 else 0.2,
    )
    seen: set[str] = set()
    for index, panel in enumerate(spec.panels):
        row, col = index // spec.cols + 1, index % spec.cols + 1
        for trace in panel.traces:
            show = bool(trace.name) and trace.legend and trace.name not in seen
            seen.add(trace.name)
            for item in _plotly_traces(trace, show):
                fig.add_trace(item, row=row, col=col)
        fig.update_xaxes(title_text=panel.xlabel, row=row, col=col)
        fig.update_yaxes(title_text=panel.ylabel, row=row, col=col)
        if panel.xlim:
            fig.update_xaxes(range=list(panel.xlim), row=row, col=col)
        if panel.ylim:
            fig.update_yaxes(range=list(panel.ylim), row=row, col=col)
        if panel.log:
            fig.update_xaxes(type="log", row=row, col=col)
            fig.update_yaxes(type="log", row=row, col=col)
        if panel.equal_aspect:
            axis = "x" if index == 0 else f"x{index + 1}"
            fig.update_yaxes(scaleanchor=axis, scaleratio=1, row=row, col=col)
    height = 450 if spec.cols == 1 else 230 * spec.rows + 80
    fig.update_layout(title_text=spec.title, height=height, template="plotly_white")
    return fig


def _plotly_traces(t: Trace, show: bool) -> list[Any]:
    import plotly.graph_objects as go

    common = {"name": t.name, "showlegend": show, "legendgroup": t.name or None}
    if t.kind == "line":
        line = {"color": t.color, "width": t.width}
        return [go.Scatter(x=t.x, y=t.y, mode="lines", line=line, opacity=t.opacity, **common)]
    if t.kind == "band":
        assert t.y_high is not None
        x = np.concatenate([t.x, t.x[::-1]])
        y = np.concatenate([t.y_high, t.y[::-1]])
        fill = {"fill": "toself", "fillcolor": t.color, "opacity": 0.2 * t.opacity}
        return [
            go.Scatter(
                x=x, y=y, mode="lines", line={"width": 0}, hoverinfo="skip", **fill,
                name=t.name, showlegend=False, legendgroup=t.name or None,
            )
        ]  # fmt: skip
    if t.kind == "scatter":
        symbol = "x" if t.marker == "x" else "circle"
        marker = {"color": t.color, "symbol": symbol, "size": 6 + 2 * t.width}
        return [go.Scatter(x=t.x, y=t.y, mode="markers", marker=marker, **common)]
    if t.kind == "bar":
        return [go.Bar(x=t.x, y=t.y, marker_color=t.color, opacity=t.opacity, **common)]
    if t.kind == "heatmap":
        assert t.z is not None
        centers_x = (t.x[:-1] + t.x[1:]) / 2
        centers_y = (t.y[:-1] + t.y[1:]) / 2
        bar = {"title": {"text": t.name}}
        return [go.Heatmap(x=centers_x, y=centers_y, z=t.z.T, colorscale="Viridis", colorbar=bar)]
    raise ValueError(f"unknown trace kind {t.kind!r}")


def save(
    spec: FigureSpec, out_dir: Path, plotly_js: str | bool = "directory", figure: Any = None
) -> list[Path]:
    """Write ``<name>.png`` and ``<name>.html`` (atomically) under ``out_dir``; returns the paths.

    ``plotly_js="directory"`` makes the page load ``plotly.min.js`` from beside it (written once,
    so a folder of figures works offline); True embeds the bundle in every page. ``figure``: the
    spec's plotly figure when the caller has built it already.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    png = out_dir / f"{spec.name}.png"
    html = out_dir / f"{spec.name}.html"
    buffer = _png_bytes(spec)
    atomic_write(png, buffer)
    page = (figure or to_plotly(spec)).to_html(include_plotlyjs=plotly_js, full_html=True)
    atomic_write(html, page.encode())
    if plotly_js == "directory":
        write_plotly_bundle(out_dir)
    return [png, html]


def _png_bytes(spec: FigureSpec) -> bytes:
    import io

    fig = to_matplotlib(spec)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    return buffer.getvalue()


def write_plotly_bundle(out_dir: Path) -> Path:
    """``plotly.min.js`` beside the pages, from the installed plotly package (no network)."""
    from plotly.offline import get_plotlyjs

    path = out_dir / "plotly.min.js"
    if not path.is_file():
        atomic_write(path, get_plotlyjs().encode())
    return path
