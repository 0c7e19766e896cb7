"""Figures. Every function takes results (or frames) and an optional ``ax``,
returns the Figure, and never calls ``plt.show()``."""

from __future__ import annotations

import functools
import math

import matplotlib
import numpy as np
from matplotlib.artist import allow_rasterization
from matplotlib.collections import PatchCollection
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from kinsens.compare.convergence import convergence_output, convergence_stability
from kinsens.indices.design import SCENARIOS
from kinsens.resources import MAX_FIGURE_PROCESSES, fork_available

__all__ = ["index_bars", "points_profile", "design_bars", "si_map", "sobol_bars", "dominant_map", "error_histograms",
           "study_figures"]

MODEL_COLORS = {"chain-sum": "#1f77b4", "closed-loop": "#d62728"}
SCENARIO_COLORS = {"baseline": "#1f77b4", "vital_reduced": "#2ca02c", "nonvital_reduced": "#d62728"}
UNIT = {"linear": "mm/mm", "angular": "mm/rad"}
#: output directions in rad (orientation groups); every other direction is a position in mm
ORIENTATION_DIRECTIONS = ("rx", "ry", "rz", "phi", "rot_norm")


def unit_of(direction: str, group: str) -> str:
    """Unit of G (output unit per source unit) for an output direction and a source group."""
    out = "rad" if direction in ORIENTATION_DIRECTIONS else "mm"
    return f"{out}/{'mm' if group == 'linear' else 'rad'}"
#: smallest font (pt) of any text at the displayed size
FONT = 9
#: CSS pixels per figure inch in the report: every figure is displayed at its own size (1 in = 96 CSS px,
#: the CSS inch), so a font of FONT pt is displayed at FONT pt
DISPLAY_DPI = 96
#: widest figure (in): 11 in = 1056 CSS px fits the report's 1116 px column unscaled
MAX_WIDTH_IN = 11.0
#: PNG resolution (dpi): twice the displayed size, sharp on high-density screens (the report shows each PNG at
#: half its pixel size); saved as a 256-colour palette PNG (:func:`save_png`)
DPI = 2 * DISPLAY_DPI
#: one style for every figure, set once per rendering (:func:`style`)
STYLE = {"font.size": 10, "axes.titlesize": 10, "axes.labelsize": 10, "xtick.labelsize": FONT,
         "ytick.labelsize": FONT, "legend.fontsize": FONT, "figure.titlesize": 11, "savefig.dpi": DPI,
         # titles at the top of their axes, not moved at draw time past top tick labels (there are none) by
         # measuring every tick label again: :func:`_fit` makes room for them (and raises one above an offset text)
         "axes.titley": 1.0,
         # glyphs unhinted: at 2x the hinting bytecode costs ~10 % of the rendering and changes nothing visible
         "text.hinting": "no_hinting"}


def _figure(figsize=None) -> Figure:
    """A Figure at :data:`DPI` on its own Agg canvas: it belongs to no backend or global state, and is laid
    out and drawn by one renderer at the resolution it is saved at (:func:`save_png`)."""
    fig = Figure(figsize=figsize, dpi=DPI)
    _canvas_class()(fig)
    fig._kinsens_layout = True  # laid out by _fit
    return fig


@functools.cache
def _canvas_class():
    """``FigureCanvasAgg`` drawing with :func:`_renderer_class`'s renderer."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    renderer_class = _renderer_class()

    class Canvas(FigureCanvasAgg):
        def get_renderer(self):  # FigureCanvasAgg.get_renderer, with the renderer below
            key = (*self.get_width_height(physical=True), self.figure.dpi)
            if self._lastKey != key:
                self.renderer = renderer_class(*key)
                self._lastKey = key
            return self.renderer

    return Canvas


@functools.cache
def _renderer_class():
    """``RendererAgg`` that remembers, across figures, the glyph layout of every text it draws and the size of
    every text it measures: matplotlib lays each text out again (~0.3 ms) in every figure, and the flagship's
    figures draw 1,458 texts of which 336 differ. The same glyphs at the same places are drawn, so the pixels
    are the same; where this matplotlib lacks the (private) layout call, it draws as matplotlib does."""
    import threading

    from matplotlib.backends.backend_agg import RendererAgg, get_hinting_flag
    from matplotlib.ft2font import FT2Font

    cached = hasattr(FT2Font, "_layout") and hasattr(RendererAgg, "_draw_text_glyphs_and_boxes")

    class Renderer(RendererAgg):
        def draw_text(self, gc, x, y, s, prop, angle, ismath=False, mtext=None):  # RendererAgg.draw_text
            # the main thread only: matplotlib keeps a font per thread (FT2Font is not thread-safe), and the
            # layouts hold their fonts (and font files) open
            if ismath or not cached or threading.current_thread() is not threading.main_thread():
                return super().draw_text(gc, x, y, s, prop, angle, ismath, mtext)
            font = self._prepare_font(prop)
            size = prop.get_size_in_points()
            layout = (s, get_hinting_flag(), mtext.get_fontfeatures() if mtext is not None else None,
                      mtext.get_language() if mtext is not None else None)
            try:
                items = _glyph_layout(font, size, self.dpi, *layout)
            except TypeError:  # features or language unhashable (a list): laid out here
                items = _glyph_layout.__wrapped__(font, size, self.dpi, *layout)
            self._draw_text_glyphs_and_boxes(
                gc, x, y, angle, ((it.ft_object, size, it.glyph_index, 0, 1, it.x, it.y) for it in items), [])

        def get_text_width_height_descent(self, s, prop, ismath):
            if ismath == "TeX":
                return super().get_text_width_height_descent(s, prop, ismath)
            return _text_metrics(s, prop, self.dpi, ismath)

    return Renderer


@functools.lru_cache(maxsize=8192)
def _glyph_layout(font, size, dpi, s, flags, features, language) -> list:
    """The glyphs of ``s`` and their offsets in ``font`` (set to ``size`` pt at ``dpi`` by the caller)."""
    return font._layout(s, flags=flags, features=features, language=language)


def _subplots(*args, figsize=None, **kwargs):
    """``plt.subplots`` without pyplot (:func:`_figure`)."""
    fig = _figure(figsize)
    return fig, fig.subplots(*args, **kwargs)


# --------------------------------------------------------------------------- #
# layout: margins computed from the texts, one pass (no tight_layout draw pass)
# --------------------------------------------------------------------------- #
#: blank margin (in) at the figure edges and between the decorations of neighbouring panels
LAYOUT_PAD = 0.1
_PT = 1.0 / 72.0  # in per pt


@functools.lru_cache(maxsize=8)
def _metrics_renderer(dpi: float, rc_key=()):
    """A renderer that measures texts at ``dpi``: one per font setting ``rc_key`` (:func:`_measured`)."""
    from matplotlib.backends.backend_agg import RendererAgg

    return RendererAgg(8, 8, dpi)


def _text_wh(s: str, prop, dpi: float) -> tuple[float, float]:
    """Width and height (in) of the box matplotlib draws the text ``s`` in (one or more lines, unrotated)."""
    _, lp_h, lp_d = _line_metrics("lp", prop, dpi)
    lines = [_line_metrics(line, prop, dpi) if line else (0.0, 0.0, 0.0) for line in s.split("\n")]
    w = max(m[0] for m in lines)
    h = max(lines[0][1], lp_h)
    for _, lh, ld in lines[1:]:
        h += max((lp_h - lp_d) * 1.2, (lh - ld) * 1.2) + max(0.0, ld - lp_d)
    return w / dpi, h / dpi


def _line_metrics(line: str, prop, dpi: float) -> tuple[float, float, float]:
    """Width, height and descent (pixels) of one line of text, as the Agg renderer measures it."""
    from matplotlib import cbook

    return _text_metrics(line, prop, dpi, cbook.is_math_text(line))


def _text_metrics(s: str, prop, dpi: float, ismath) -> tuple[float, float, float]:
    """``RendererAgg.get_text_width_height_descent`` (pixels) at ``dpi``, remembered: keyed also by the font
    files ``prop`` resolves to and the rcParams the measure reads (a ``FontProperties`` names a generic family
    such as 'sans-serif', which the rcParams map to a font)."""
    from matplotlib import font_manager

    rc = matplotlib.rcParams
    find = getattr(font_manager.fontManager, "_find_fonts_by_props", None)
    fonts = tuple(find(prop)) if find is not None else (font_manager.findfont(prop),)
    return _measured(s, prop, dpi, ismath, fonts, rc["text.hinting"], rc["text.hinting_factor"],
                     rc["text.kerning_factor"], rc["mathtext.fontset"])


@functools.lru_cache(maxsize=16384)
def _measured(s, prop, dpi, ismath, *rc_key) -> tuple[float, float, float]:
    # a renderer per font setting: its mathtext parser remembers parses by FontProperties, not by font files
    return _metrics_renderer(dpi, rc_key).get_text_width_height_descent(s, prop, ismath)


def _box(text, s=None) -> tuple[float, float]:
    """Width and height (in) of the (rotated) bounding box of a Text artist (or of the string ``s`` in its font)."""
    s = text.get_text() if s is None else s
    if not s:
        return 0.0, 0.0
    w, h = _text_wh(s, text.get_fontproperties(), text.get_figure(root=True).dpi)
    a = math.radians(text.get_rotation())
    c, n = abs(math.cos(a)), abs(math.sin(a))
    return w * c + h * n, w * n + h * c


def _wrap(text, width: float) -> None:
    """Break ``text`` (a Text artist) at spaces into lines no wider than ``width`` (in), if it is wider."""
    s = text.get_text()
    if not s or "\n" in s or _box(text)[0] <= width:
        return
    lines, line = [], ""
    for word in s.split(" "):
        trial = f"{line} {word}" if line else word
        if line and _box(text, trial)[0] > width:
            lines.append(line)
            line = word
        else:
            line = trial
    text.set_text("\n".join(lines + [line]))


def _drawn_ticks(axis):
    """(position in axes fraction, label) of the tick labels ``axis`` will draw, major and minor."""
    tr = axis.get_transform()
    lo, hi = tr.transform(np.sort(axis.get_view_interval()))
    span = hi - lo
    out = []
    for locs, fmt in ((axis.get_majorticklocs(), axis.get_major_formatter()),
                      (axis.get_minorticklocs(), axis.get_minor_formatter())):
        locs = np.asarray(locs, dtype=float)
        t = tr.transform(locs) if len(locs) else locs
        keep = (t >= lo - 1e-10 * abs(span)) & (t <= hi + 1e-10 * abs(span))
        if not keep.any():
            continue
        labels = fmt.format_ticks(list(locs[keep]))
        out += [((ti - lo) / span if span else 0.5, lab) for ti, lab in zip(t[keep], labels) if lab]
    if axis.axes.xaxis is axis and axis.axes.xaxis_inverted() or axis.axes.yaxis is axis and axis.axes.yaxis_inverted():
        out = [(1.0 - f, lab) for f, lab in out]
    return out


def _extents(ax, w, h) -> list:
    """How far (in) the decorations of ``ax`` (tick labels, axis labels, title, legend, inset axes) reach beyond
    its box of ``w`` x ``h`` in: [left, right, bottom, top]."""
    ext = [0.0, 0.0, 0.0, 0.0]
    offset_top = 0.0
    if not ax.axison or not ax.get_visible():
        return ext
    for axis, vertical in ((ax.xaxis, False), (ax.yaxis, True)):
        if not axis.get_visible():
            continue
        params = axis.get_tick_params()
        sides = ("left", "right") if vertical else ("bottom", "top")
        shown = [side for side in sides if params.get(f"label{side}", False)]
        tick = axis.majorTicks[0]
        off = (tick.get_tick_padding() + tick.get_pad()) * _PT
        band = off if any(params.get(side, False) for side in sides) else 0.0
        labels = _drawn_ticks(axis) if shown else []
        label_band = 0.0
        if labels:
            lab = tick.label1
            boxes = [(f, *_box(lab, t)) for f, t in labels]
            depth = max((bw if vertical else bh) for _, bw, bh in boxes)
            label_band = off + depth
            ha = lab.get_ha()
            for f, bw, bh in boxes:  # the end labels reach past the box
                if vertical:
                    ext[3] = max(ext[3], bh / 2 - (1 - f) * h)
                    ext[2] = max(ext[2], bh / 2 - f * h)
                else:
                    left = {"center": bw / 2, "right": bw, "left": 0.0}.get(ha, bw)
                    right = {"center": bw / 2, "left": bw, "right": 0.0}.get(ha, bw)
                    ext[0] = max(ext[0], left - f * w)
                    ext[1] = max(ext[1], right - (1 - f) * w)
        offset = axis.get_major_formatter().get_offset() if labels else ""
        label = axis.label
        lab_w, lab_h = _box(label) if label.get_visible() and label.get_text() else (0.0, 0.0)
        depth_label = (axis.labelpad * _PT + (lab_w if vertical else lab_h)) if lab_h else 0.0
        for side in shown or sides[:1]:
            k = {"left": 0, "right": 1, "bottom": 2, "top": 3}[side]
            d = max(band, label_band)
            if side == axis.get_label_position():
                d += depth_label
            ext[k] = max(ext[k], d)
        # the axis label (even an empty one) just outside the tick labels, placed now: not measured again at draw
        beyond = (label_band + axis.labelpad * _PT) / (w if vertical else h)
        where = {"left": (-beyond, 0.5), "right": (1 + beyond, 0.5), "bottom": (0.5, -beyond),
                 "top": (0.5, 1 + beyond)}[axis.get_label_position()]
        axis.set_label_coords(*where)
        if offset:  # the y offset text sits above the axes (the title goes above it), the x one below
            oh = _box(axis.offsetText, offset)[1]
            if vertical:
                offset_top = oh + 3 * _PT
            else:
                ext[2] = max(ext[2], label_band + oh + depth_label)
    title_h = 0.0
    for loc in ("center", "left", "right"):
        text = ax.get_title(loc)
        if text:
            tw, th = _box(ax.title, text)
            title_h = max(title_h, th)
            if loc == "center":
                ext[0] = max(ext[0], (tw - w) / 2)
                ext[1] = max(ext[1], (tw - w) / 2)
    if title_h:  # titles at a fixed height (STYLE's axes.titley: not moved at draw), above an offset text
        ax.title.set_y(1.0 + offset_top / h)
        ext[3] = max(ext[3], offset_top + matplotlib.rcParams["axes.titlepad"] * _PT + title_h)
    ext[3] = max(ext[3], offset_top)
    pos = ax.get_position()
    for child in getattr(ax, "child_axes", []):  # inset axes (colorbars): their box and decorations
        loc = child.get_axes_locator()
        cb = loc(child, None) if loc is not None else child.get_position()  # in figure fraction, as drawn
        x0, y0 = (cb.x0 - pos.x0) / pos.width, (cb.y0 - pos.y0) / pos.height
        cw, ch = cb.width / pos.width, cb.height / pos.height
        ce = _extents(child, cw * w, ch * h)
        ext[0] = max(ext[0], -x0 * w + ce[0])
        ext[1] = max(ext[1], (x0 + cw - 1) * w + ce[1])
        ext[2] = max(ext[2], -y0 * h + ce[2])
        ext[3] = max(ext[3], (y0 + ch - 1) * h + ce[3])
    return ext


def _fit(fig, top=(), gap=LAYOUT_PAD, pad=LAYOUT_PAD):
    """Lay ``fig``'s grid of panels out so that every panel's decorations fit, the way ``tight_layout`` does
    but computed from the texts (no draw pass): margins and gaps from the tick labels the axes will draw,
    their labels, titles, inset axes (colorbars) and the legends outside the panels.

    ``top``: figure-level artists stacked from the top edge down (a suptitle, a figure legend), in order.
    A legend anchored below its panel is moved just under the panel's decorations; one anchored to the right
    is kept there and made room for.
    """
    from matplotlib.legend import Legend

    if not getattr(fig, "_kinsens_layout", False):  # a caller's figure (``ax`` given): matplotlib's layout
        fig.tight_layout()
        return
    W, H = fig.get_size_inches()
    dpi = fig.dpi
    renderer = fig.canvas.get_renderer()
    grid = [a for a in fig.axes if a.get_subplotspec() is not None]
    if not grid:
        return
    nrows, ncols = grid[0].get_subplotspec().get_gridspec().get_geometry()
    y = H - pad  # the top stack
    for art in top:
        if isinstance(art, Legend):
            art.set_bbox_to_anchor((0.5, y / H), transform=fig.transFigure)
            y = art.get_window_extent(renderer).y0 / dpi - gap / 2
        else:
            art.set_y(y / H)
            art.set_verticalalignment("top")
            y -= _box(art)[1] + gap / 2
    top_used = H - pad - y
    for a in grid:  # a title wider than the figure: on two or more lines
        _wrap(a.title, W - 2 * pad)
    below = {}
    for a in grid:
        leg = a.get_legend()
        if leg is not None and leg.get_bbox_to_anchor().bounds != a.bbox.bounds:
            anchor = a.transAxes.inverted().transform(leg.get_bbox_to_anchor().get_points())
            if anchor[:, 1].max() < 0:
                below[a] = leg
    params = None
    for k in range(4):  # the tick locators and the legend anchors depend on the panel sizes
        L, R, B, T = [0.0] * ncols, [0.0] * ncols, [0.0] * nrows, [0.0] * nrows
        for a in grid:
            if a.get_aspect() != "auto":
                a.apply_aspect()  # the box (or the limits) as drawn
            pos, slot = a.get_position(), a.get_position(original=True)
            w, h = pos.width * W, pos.height * H
            e = _extents(a, w, h)
            leg = a.get_legend()
            if a in below:
                x = below[a].get_bbox_to_anchor().get_points()
                fx = a.transAxes.inverted().transform(x)[:, 0].mean()
                below[a].set_bbox_to_anchor((fx, -(e[2] + gap / 2) / h), transform=a.transAxes)
            if leg is not None and leg.get_bbox_to_anchor().bounds != a.bbox.bounds:
                lb, ab = leg.get_window_extent(renderer), a.bbox
                e = [max(e[0], (ab.x0 - lb.x0) / dpi), max(e[1], (lb.x1 - ab.x1) / dpi),
                     max(e[2], (ab.y0 - lb.y0) / dpi), max(e[3], (lb.y1 - ab.y1) / dpi)]
            e = [e[0] - (pos.x0 - slot.x0) * W, e[1] - (slot.x1 - pos.x1) * W,  # reach beyond the slot
                 e[2] - (pos.y0 - slot.y0) * H, e[3] - (slot.y1 - pos.y1) * H]
            ss = a.get_subplotspec()
            r0, r1 = ss.rowspan.start, ss.rowspan.stop - 1
            c0, c1 = ss.colspan.start, ss.colspan.stop - 1
            L[c0], R[c1] = max(L[c0], e[0]), max(R[c1], e[1])
            T[r0], B[r1] = max(T[r0], e[3]), max(B[r1], e[2])
        if k == 3:  # the labels, titles and legends placed for the final panel sizes
            break
        left, right = pad + L[0], pad + R[-1]
        bottom, top_m = pad + B[-1], pad + top_used + T[0]
        wgap = max([R[c] + L[c + 1] + gap for c in range(ncols - 1)], default=0.0)
        hgap = max([B[r] + T[r + 1] + gap for r in range(nrows - 1)], default=0.0)
        cell_w = max((W - left - right - (ncols - 1) * wgap) / ncols, 0.3)
        cell_h = max((H - bottom - top_m - (nrows - 1) * hgap) / nrows, 0.3)
        new = {"left": left / W, "right": 1 - right / W, "bottom": bottom / H, "top": 1 - top_m / H,
               "wspace": wgap / cell_w, "hspace": hgap / cell_h}
        if params is not None and all(abs(new[key] - params[key]) < 1e-4 for key in new):
            break  # converged: this pass placed everything for the panels as they are
        params = new
        fig.subplots_adjust(**new)


def _fix_ticks(ax) -> None:
    """Fix the major ticks of the linear axes of ``ax`` (and its inset axes) to those inside the view, the
    figure being final (:func:`save_png`): matplotlib creates a Tick (three lines, two texts) for every location
    a locator returns, one step past each end included, and draws only those inside."""
    from matplotlib.ticker import FixedLocator, NullLocator

    if ax.get_aspect() != "auto":
        ax.apply_aspect()  # the limits (or the box) as drawn
    for axis in (ax.xaxis, ax.yaxis):
        loc = axis.get_major_locator()
        if isinstance(loc, (FixedLocator, NullLocator)) or axis.get_scale() != "linear":
            continue
        lo, hi = sorted(axis.get_view_interval())
        tol = 1e-10 * max(hi - lo, abs(hi), abs(lo), 1e-300)
        locs = [x for x in axis.get_majorticklocs() if lo - tol <= x <= hi + tol]
        axis.set_major_locator(FixedLocator(locs))
    for child in getattr(ax, "child_axes", []):
        _fix_ticks(child)


def _one_tick_each(ax) -> list:
    """Have every axis of ``ax`` (and of its inset axes) draw all its ticks with one Tick object; returns the
    axes switched (:func:`save_png` switches them back after its draw).

    matplotlib's ``Axis.draw`` makes a Tick (three lines, two texts, ~1 ms to create) per location and measures
    every tick label for the axis label's place. :func:`_draw_axis` moves the axis' first Tick, which every other
    one copies its properties from (``Axis._copy_tick_props``), to each location in turn and draws it there: the
    same artists drawn in the same order, so the pixels are the same. An axis whose ticks were made one by one
    (a caller may have styled one), or of a class with its own ``draw`` (3D), is left to matplotlib."""
    from matplotlib.axis import Axis

    if not _one_tick_supported():
        return []
    switched = []
    for axis in (ax.xaxis, ax.yaxis):
        if (type(axis).draw is Axis.draw and "draw" not in axis.__dict__ and _ticks_made(axis) <= 1
                and _ticks_made(axis, "minorTicks") <= 1):
            axis.draw = functools.partial(_draw_axis, axis)
            switched.append(axis)
    for child in getattr(ax, "child_axes", []):
        switched += _one_tick_each(child)
    return switched


def _ticks_made(axis, ticks: str = "majorTicks") -> int:
    """How many Ticks ``axis`` holds in ``ticks`` ("majorTicks" or "minorTicks"; 0 before matplotlib makes the
    first)."""
    return len(axis.__dict__.get(ticks, ()))


def _set_ticks(axis, locs, labels=None, **kwargs) -> None:
    """``axis.set_ticks(locs, labels, **kwargs)`` without making a Tick per location: matplotlib's own call, with
    the axis' first Tick standing in for every one (:func:`_one_tick_each` draws them from it). ``kwargs``
    style the tick labels, as they would style every Tick."""
    if not _one_tick_supported() or _ticks_made(axis) > 1:  # Ticks made already: each is styled (matplotlib)
        axis.set_ticks(locs, labels, **kwargs)
        return

    def one_tick(numticks=None):
        n = len(axis.get_majorticklocs()) if numticks is None else numticks
        return axis.majorTicks[:1] * n

    axis.get_major_ticks = one_tick
    try:
        axis.set_ticks(locs, labels, **kwargs)
    finally:
        del axis.get_major_ticks


@functools.cache
def _one_tick_supported() -> bool:
    """Whether this matplotlib has the (private) members :func:`_draw_axis` uses; where one is gone, every axis
    is drawn by matplotlib's own ``Axis.draw``."""
    from matplotlib import axis as maxis
    from matplotlib import transforms as mtransforms

    return (hasattr(mtransforms, "_interval_contains_close")
            and all(hasattr(maxis.Axis, m) for m in ("_tick_group_visible", "_update_label_position",
                                                      "_update_offset_text_position", "get_majorticklocs"))
            and hasattr(maxis.Tick, "update_position"))


@allow_rasterization
def _draw_axis(axis, renderer) -> None:
    """``Axis.draw`` (matplotlib 3.11) with one Tick per tick group, moved to each location in turn
    (:func:`_one_tick_each`); the tick labels are measured only where an x offset text is placed below them
    (an axis label not placed by :func:`_fit` is placed by matplotlib, from Ticks it makes)."""
    from matplotlib import transforms as mtransforms
    from matplotlib.ticker import NullLocator

    if not axis.get_visible():
        return
    renderer.open_group("matplotlib.axis", gid=axis.get_gid())
    lo, hi = sorted(axis.get_view_interval())
    interval_t = axis.get_transform().transform([lo, hi])
    tlb1, tlb2 = [], []
    for kw, ticker, locs, ticks in ((axis._major_tick_kw, axis.major, axis.get_majorticklocs, "majorTicks"),
                                    (axis._minor_tick_kw, axis.minor, axis.get_minorticklocs, "minorTicks")):
        if not axis._tick_group_visible(kw) or isinstance(ticker.locator, NullLocator):
            continue
        locs = locs()
        labels = ticker.formatter.format_ticks(locs)
        tick = getattr(axis, ticks)[0]
        measure = axis.axis_name == "x" and axis.major.formatter.get_offset()  # an x offset text: below the labels
        for loc, label in zip(locs, labels):
            try:
                loc_t = axis.get_transform().transform(loc)
            except AssertionError:  # a masked value of some scales (as Axis._update_ticks)
                continue
            if not mtransforms._interval_contains_close(interval_t, loc_t):
                continue
            tick.update_position(loc)
            tick.label1.set_text(label)
            tick.label2.set_text(label)
            if measure:
                for lab, out in ((tick.label1, tlb1), (tick.label2, tlb2)):
                    if lab.get_visible() and lab.get_in_layout():
                        out.append(lab.get_window_extent(renderer))
            tick.draw(renderer)
    axis._update_label_position(renderer)  # a no-op where _fit placed the label (set_label_coords)
    axis.label.draw(renderer)
    axis._update_offset_text_position(tlb1, tlb2)
    axis.offsetText.set_text(axis.major.formatter.get_offset())
    axis.offsetText.draw(renderer)
    renderer.close_group("matplotlib.axis")
    axis.stale = False


def _cells(ax, values, x_edges=None, y_edges=None, **kwargs):
    """``values`` (rows x columns) as coloured cells, row 0 at the top: what ``ax.imshow(values,
    interpolation="nearest")`` draws (cells centred on the integers, or between ``x_edges`` / ``y_edges``), as a
    QuadMesh, which Agg fills cell by cell instead of resampling an image to every output pixel (cheaper for
    a large panel; an image is cheaper for a small one)."""
    n, m = np.shape(values)
    x = np.arange(m + 1) - 0.5 if x_edges is None else np.asarray(x_edges, dtype=float)
    y = np.arange(n + 1) - 0.5 if y_edges is None else np.asarray(y_edges, dtype=float)
    mesh = ax.pcolormesh(x, y, values, antialiased=False, **kwargs)
    ax.set_xlim(x[0], x[-1])
    ax.set_ylim(y[-1], y[0])
    return mesh


def _bars(ax, pos, length, width, *, base=0.0, err=None, horizontal=False, capsize=0.0, error_kw=None,
          label=None, errors=None, **style):
    """Bars centred at ``pos`` from ``base`` to ``base + length`` (NaN: no bar), as one PolyCollection, with
    symmetric error bars ``err`` (black, as ``ax.bar``'s): the chart ``ax.bar`` / ``ax.barh`` draw, but one
    artist instead of a Rectangle patch per bar (each of which updates the data limits when it is added).
    ``style``: PolyCollection properties (``facecolor``, ``edgecolor``, ``linewidth``, ``alpha``). With a list
    ``errors``, the error bars are appended to it, to be drawn with those of other bars in one call
    (:func:`_error_bars`)."""
    from matplotlib.collections import PolyCollection

    pos = np.asarray(pos, dtype=float)
    base = np.broadcast_to(np.asarray(base, dtype=float), pos.shape)
    end = base + np.asarray(length, dtype=float)
    ok = np.isfinite(base) & np.isfinite(end)
    lo, hi = pos - width / 2, pos + width / 2
    verts = np.stack([np.c_[lo, base], np.c_[lo, end], np.c_[hi, end], np.c_[hi, base]], axis=1)[ok]
    if horizontal:
        verts = verts[..., ::-1]
    n = len(pos)
    style = {k: (v[ok] if isinstance(v, np.ndarray) and v.shape[:1] == (n,) else v) for k, v in style.items()}
    col = PolyCollection(verts, label=label, **style)
    (col.sticky_edges.x if horizontal else col.sticky_edges.y).extend(np.unique(base[ok]).tolist())
    ax.add_collection(col, autolim=True)
    if err is not None:
        bars = (pos[ok], end[ok], np.nan_to_num(np.asarray(err, dtype=float)[ok]))
        if errors is None:
            _error_bars(ax, [bars], horizontal=horizontal, capsize=capsize, error_kw=error_kw)
        else:
            errors.append(bars)
    ax.autoscale_view()
    return col


def _error_bars(ax, bars, *, horizontal=False, capsize=0.0, error_kw=None) -> None:
    """Black symmetric error bars at the ends of bars: ``bars`` a list of (positions, ends, half-widths)."""
    if not bars:
        return
    pos, end, err = (np.concatenate(parts) for parts in zip(*bars))
    kw = {"fmt": "none", "ecolor": "k", "capsize": capsize, **(error_kw or {})}
    if horizontal:
        ax.errorbar(end, pos, xerr=err, **kw)
    else:
        ax.errorbar(pos, end, yerr=err, **kw)


def index_bars(indices, which: str = "G"):
    """Paper Figs. 6-9: G (or VG) per source, one panel per unit group × direction,
    the models side by side. ``indices`` is the indices.csv frame."""
    df = indices[~indices["direction"].isin(["norm", "rot_norm"])]
    groups = list(dict.fromkeys(df["group"]))
    dirs = list(dict.fromkeys(df["direction"]))
    models = list(dict.fromkeys(df["model"]))
    # panels per row: as many directions as leave each source label ~0.17 in (a hexapod's 42 sources take a
    # whole row per direction; PAR2's and a 6R arm's every direction side by side)
    most = max((df.loc[df["group"] == g, "source"].nunique() for g in groups), default=1)
    ncol = max(1, min(len(dirs), int(MAX_WIDTH_IN // max(2.4, 0.17 * most + 0.9))))
    per_group = -(-len(dirs) // ncol)
    figsize = ((min(5.2 * len(dirs), MAX_WIDTH_IN), 3.4 * len(groups)) if ncol == len(dirs)
               else (MAX_WIDTH_IN, 3.4 * len(groups) * per_group))
    fig, axes = _subplots(len(groups) * per_group, ncol, figsize=figsize, squeeze=False)
    width = 0.8 / len(models)
    for r, g in enumerate(groups):
        for c, d in enumerate(dirs):
            ax = axes[r * per_group + c // ncol, c % ncol]
            sub = df[(df["group"] == g) & (df["direction"] == d)]
            srcs = list(dict.fromkeys(sub["source"]))
            xpos = np.arange(len(srcs))
            for m_i, m in enumerate(models):
                vals = sub[sub["model"] == m].set_index("source").loc[srcs, which].to_numpy()
                _bars(ax, xpos + (m_i - (len(models) - 1) / 2) * width, vals, width, label=m,
                      facecolor=MODEL_COLORS.get(m, "#555555"))
            _set_ticks(ax.xaxis, xpos, srcs, rotation=45 if len(srcs) <= 20 else 90)
            ax.axhline(0, color="k", lw=0.6)
            unit = unit_of(d, g) if which == "G" else f"({unit_of(d, g)})²"
            ax.set_title(f"{which}_{d}, {g} sources")
            ax.set_ylabel(f"{which} [{unit}]")
            ax.grid(axis="y", alpha=0.3)
        for c in range(len(dirs), per_group * ncol):  # the empty places of the group's last row
            axes[r * per_group + c // ncol, c % ncol].axis("off")
    axes[0, -1].legend(fontsize=FONT, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # off the bars
    st = fig.suptitle(f"{'Workspace mean' if which == 'G' else 'Workspace variance'} of SI "
                      f"(eq. {23 if which == 'G' else 24})")
    _fit(fig, top=[st])
    return fig


def points_profile(points, evaluation: str = "deterministic"):
    """Paper Figs. 10-12: error norm at each representative point, per scenario
    (one panel per model). ``points`` is the points.csv frame."""
    df = points[points["evaluation"] == evaluation]
    models = list(dict.fromkeys(df["model"]))
    fig, axes = _subplots(1, len(models), figsize=(min(5.5 * len(models), MAX_WIDTH_IN), 3.6), squeeze=False,
                             sharey=True)
    for ax, m in zip(axes[0], models):
        for s in SCENARIOS:
            sub = df[(df["model"] == m) & (df["scenario"] == s)]
            ax.plot(sub["point"], sub["error_mm"], "o-", label=s, color=SCENARIO_COLORS[s])
        ax.set_title(f"{m} ({evaluation})")
        ax.set_xlabel("representative point")
        ax.set_ylabel("position error norm [mm]")
        ax.tick_params(axis="x", rotation=60)
        ax.grid(alpha=0.3)
    axes[0, -1].legend(fontsize=FONT, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # off the data
    _fit(fig)
    return fig


def design_bars(design):
    """Paper Fig. 14: mean error over the points, with and without precision design,
    for every model and evaluation. ``design`` is the precision_design.csv frame."""
    combos = list(dict.fromkeys(zip(design["model"], design["evaluation"])))
    fig, ax = _subplots(figsize=(min(max(5.0, 1.8 * len(combos) + 2), MAX_WIDTH_IN), 3.8))
    width = 0.8 / len(SCENARIOS)
    xpos = np.arange(len(combos))
    for i, s in enumerate(SCENARIOS):
        vals = [design[(design["model"] == m) & (design["evaluation"] == e) & (design["scenario"] == s)]
                ["mean_error_mm"].iloc[0] for m, e in combos]
        bars = ax.bar(xpos + (i - 1) * width, vals, width, label=s, color=SCENARIO_COLORS[s])
        ax.bar_label(bars, fmt="%.3g", fontsize=FONT)
    _set_ticks(ax.xaxis, xpos, [f"{m}\n{e}" for m, e in combos])
    ax.set_ylabel("mean position error [mm]")
    ax.set_title("Precision design (paper Fig. 14)")
    ax.legend(fontsize=FONT, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # off the bars
    ax.grid(axis="y", alpha=0.3)
    _fit(fig)
    return fig


def si_map(result, workspace, direction: str | None = None):
    """SI over a rectangular workspace, one panel per source.

    ``direction`` is an output name, or None for the norm over directions.
    """
    if not workspace.is_map:
        raise ValueError("si_map needs a two-dimensional workspace grid.")
    nx, nz = workspace.grid_shape
    c0, c1 = workspace.map_columns()
    SI = result.SI
    if direction is None:
        vals, label = np.linalg.norm(SI, axis=1), "||SI||"
    else:
        vals, label = SI[:, list(result.outputs).index(direction), :], f"SI_{direction}"
    n = len(result.sources)
    ncol = min(n, 4)
    nrow = int(np.ceil(n / ncol))
    fig, axes = _subplots(nrow, ncol, figsize=(MAX_WIDTH_IN / 4 * ncol, 2.5 * nrow + 0.6), squeeze=False)
    P = workspace.points
    ext = [P[:, c0].min(), P[:, c0].max(), P[:, c1].max(), P[:, c1].min()]
    for j in range(nrow * ncol):
        ax = axes.flat[j]
        if j >= n:
            ax.axis("off")
            continue
        img = vals[:, j].reshape(nx, nz).T
        im = ax.imshow(img, extent=ext, aspect="auto", cmap="viridis")
        ax.set_title(f"{result.sources[j]} [{UNIT[result.groups[j]]}]", fontsize=FONT)
        # every panel spans the same workspace: x ticks on the lowest panel of a column, z on the first column
        if j + ncol < n:
            _set_ticks(ax.xaxis, [])
        if j % ncol:
            _set_ticks(ax.yaxis, [])
        ax.tick_params(labelsize=FONT)
        ax.locator_params(axis="both", nbins=3)
        cb = fig.colorbar(im, cax=ax.inset_axes([1.05, 0.0, 0.06, 1.0]))  # one scale per source
        cb.ax.tick_params(labelsize=FONT)
        cb.ax.locator_params(nbins=4)
    st = fig.suptitle(f"{label} over the workspace ({result.model}); x [mm] across, z [mm] down", fontsize=FONT + 1)
    _fit(fig, top=[st])
    return fig


def figure_jobs(ctx) -> dict:
    """Every figure of a study whose data exist: ``{file stem: builder}``.

    The builders are zero-argument callables returning a Figure, so that a
    caller can render any subset (e.g. in parallel worker processes).
    """
    jobs = {}
    f = ctx.frames
    jobs["fig_sketch"] = lambda: mechanism_sketch(ctx.mechanism, ctx.workspace, ctx.points)
    jobs["fig_G"] = lambda: index_bars(f["indices"], "G")
    jobs["fig_VG"] = lambda: index_bars(f["indices"], "VG")
    for ev in dict.fromkeys(f["points"]["evaluation"]):
        jobs[f"fig_points_{ev}"] = lambda ev=ev: points_profile(f["points"], ev)
    jobs["fig_precision_design"] = lambda: design_bars(f["precision_design"])
    if ctx.workspace.is_map:
        for model in ctx.spec.models:
            jobs[f"fig_SI_map_{model}"] = lambda model=model: si_map(ctx.results[("indices", model)], ctx.workspace)
    if "gsa" in f and (f["gsa"]["method"] == "sobol").any():
        jobs["fig_sobol"] = lambda: sobol_bars(f["gsa"])
        mc = [ctx.results[("mc", m, "workspace")] for m in ctx.spec.models if ("mc", m, "workspace") in ctx.results]
        if ctx.workspace.is_map and mc and "sobol_ST" in mc[0].per_pose:
            jobs["fig_dominant_source"] = lambda: dominant_map(mc, ctx.workspace)
    if "gsa" in f and (f["gsa"]["method"] == "morris").any():
        jobs["fig_morris"] = lambda: morris_plot(f["gsa"])
    if "gsa" in f and f["gsa"]["method"].isin(["efast", "delta"]).any():
        jobs["fig_efast_delta"] = lambda: efast_delta_bars(f["gsa"])
    mcd = [ctx.results[("design", m, "monte-carlo")] for m in ctx.spec.models
           if ("design", m, "monte-carlo") in ctx.results]
    if mcd:
        jobs["fig_error_histograms"] = lambda: error_histograms(mcd, spec_mm=ctx.spec.spec_mm)
    jobs.update(report_figure_jobs(ctx))
    jobs.update(calibration_figure_jobs(ctx))
    jobs.update(allocation_figure_jobs(ctx))
    return jobs


def style():
    """A context in which figures are built with :data:`STYLE` (matplotlib's global rcParams are restored)."""
    return matplotlib.rc_context(STYLE)


def study_figures(ctx) -> dict:
    """Every figure of a study, keyed by file stem (built now)."""
    with style():
        return {name: build() for name, build in figure_jobs(ctx).items()}


def save_png(fig, path, dpi: int = DPI) -> None:
    """Draw ``fig`` once on an Agg canvas at ``dpi`` and save it as a 256-colour palette PNG.

    The palette (Pillow's fast octree quantiser) keeps a 2x PNG smaller than the 1x RGBA PNG it replaces
    (flagship: 0.97 MB for 16 figures at 192 dpi against 1.28 MB at 100 dpi); the figures are flat colours,
    anti-aliased edges and colour maps, which 256 colours hold without visible banding.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image

    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else _canvas_class()(fig)
    fig.set_dpi(dpi)
    one_tick = []
    for ax in fig.axes:  # the figure is final: no tick objects for the locations outside the view
        _fix_ticks(ax)
        one_tick += _one_tick_each(ax)
    try:
        canvas.draw()
    finally:  # for this draw only: a caller may style single tick labels and draw the figure again
        for axis in one_tick:
            del axis.draw
    rgb = Image.frombytes("RGB", canvas.get_width_height(), canvas.buffer_rgba(), "raw", "RGBX")  # alpha dropped
    img = rgb.quantize(256, method=Image.Quantize.FASTOCTREE)
    img.save(path, format="png", dpi=(dpi, dpi))


#: CPU time (s) of the flagship's figures (build and save, one warm process), rounded, by file-stem prefix (others:
#: 0.2): the processes of :func:`render_figures` take the dearest first, so that the last figure taken is a cheap one
FIGURE_COST = {"fig_SI_map": 0.6, "fig_rank_chart": 0.6, "fig_agreement": 0.35, "fig_VG": 0.35,
               "fig_convergence": 0.35, "fig_sobol": 0.3, "fig_error_histograms": 0.3, "fig_G": 0.2,
               "fig_tornado": 0.17, "fig_p95_map": 0.16, "fig_tolerance_stack": 0.15, "fig_morris": 0.13,
               "fig_points": 0.12, "fig_dominant_source": 0.12, "fig_precision_design": 0.1, "fig_sketch": 0.07}


def _cost(name: str) -> float:
    return max((c for p, c in FIGURE_COST.items() if name.startswith(p)), default=0.2)


class FigureError(RuntimeError):
    """A figure could not be rendered (in this process or in a worker process)."""


def _render_one(jobs, name, folder, dpi) -> None:
    fig = jobs[name]()
    save_png(fig, f"{folder}/{name}.png", dpi)


#: the name of a forked figure worker process
WORKER_NAME = "kinsens-figure-worker"
#: the figures of the rendering in progress, inherited by the forked workers: (jobs, names, folder, dpi, counter)
_FORKED = None


def _next(counter, n):
    """The index of the next figure to render (shared by every process), or None when all are taken."""
    with counter.get_lock():
        i = counter.value
        if i >= n:
            return None
        counter.value = i + 1
        return i


def _worker(conn) -> None:
    """A forked worker: renders the next figure until none is left; reports each to the parent on ``conn``."""
    import traceback

    jobs, names, folder, dpi, counter = _FORKED
    try:
        with style():
            while (i := _next(counter, len(names))) is not None:
                try:
                    _render_one(jobs, names[i], folder, dpi)
                except BaseException as exc:  # noqa: BLE001 - reported to the parent, which raises it
                    conn.send(("error", names[i], f"{type(exc).__name__}: {exc}", traceback.format_exc()))
                    return
                conn.send(("done", names[i], None, None))
    finally:
        conn.close()


def render_figures(ctx, names, folder, dpi: int = DPI, *, n_jobs: int = 1, meanwhile=None,
                   timeout_s: float = 600.0) -> list:
    """Build the figures ``names`` of ``ctx`` and save them as ``folder/<name>.png`` (:func:`save_png`).

    With ``n_jobs`` > 1 (Linux), ``n_jobs - 1`` worker processes are forked (at most
    :data:`kinsens.resources.MAX_FIGURE_PROCESSES` processes in all, one per figure at most): they inherit the
    study and the imported matplotlib (nothing is pickled or imported again), and every process, this one
    included, renders the next figure not yet taken (dearest first, :data:`FIGURE_COST`) until none is left. A
    figure is drawn by the same code whichever process draws it, so its bytes do not depend on ``n_jobs``.
    ``meanwhile`` (a callable, e.g. writing the CSVs) runs in this process once the workers are started, before
    it renders.

    A figure that fails, a worker that dies, or no worker reporting for ``timeout_s`` raises
    :class:`FigureError` (the workers are stopped first); a failing figure's error names it.
    """
    names = list(names)
    jobs = figure_jobs(ctx)
    n_proc = max(1, min(int(n_jobs), len(names), MAX_FIGURE_PROCESSES))
    if n_proc == 1 or not fork_available():
        if meanwhile is not None:
            meanwhile()
        with style():
            for name in names:
                try:
                    _render_one(jobs, name, folder, dpi)
                except Exception as exc:
                    raise FigureError(f"Figure '{name}' could not be rendered: {type(exc).__name__}: {exc}") from exc
        return names
    return _render_forked(jobs, names, folder, dpi, n_proc, meanwhile, timeout_s)


def _render_forked(jobs, names, folder, dpi, n_proc, meanwhile, timeout_s) -> list:
    import multiprocessing
    import warnings
    from multiprocessing.connection import wait

    global _FORKED
    mp = multiprocessing.get_context("fork")
    order = sorted(names, key=lambda n: (-_cost(n), names.index(n)))
    counter = mp.Value("i", 0)
    _FORKED = (jobs, order, folder, dpi, counter)
    procs, conns, done = [], {}, set()
    try:
        with warnings.catch_warnings():
            # Python >= 3.12 warns about fork() in a process with threads (numba's, BLAS'): the workers run
            # only this module's drawing code and exit without running the parent's atexit handlers
            warnings.filterwarnings("ignore", message=r".*use of fork\(\) may lead to deadlocks",
                                    category=DeprecationWarning)
            for _ in range(n_proc - 1):
                recv, send = mp.Pipe(duplex=False)
                p = mp.Process(target=_worker, args=(send,), daemon=True, name=WORKER_NAME)
                p.start()
                send.close()
                procs.append(p)
                conns[recv] = p
        if meanwhile is not None:
            meanwhile()
        pending = set(conns)

        def collect(timeout):
            """Read what the workers reported (waiting up to ``timeout`` s); raise on a failure."""
            if not pending:
                return
            ready = wait(list(pending) + [p.sentinel for p in procs if p.is_alive() or p.exitcode], timeout)
            if not ready and timeout:
                raise FigureError(f"No figure was rendered for {timeout:g} s; the figure workers were stopped.")
            for r in ready:
                if r in pending:
                    try:
                        kind, name, msg, tb = r.recv()
                    except EOFError:  # the worker exited: a clean exit closed its end after its last figure
                        pending.discard(r)
                        p = conns[r]
                        p.join(timeout=5)
                        if p.exitcode not in (0, None):
                            raise FigureError(f"A figure worker process died (exit code {p.exitcode}) before "
                                              "it had drawn its figures.") from None
                        continue
                    if kind == "error":
                        raise FigureError(f"Figure '{name}' could not be rendered (worker process): {msg}\n"
                                          f"{tb}")
                    done.add(name)
            for p in procs:
                if p.exitcode not in (0, None):
                    raise FigureError(f"A figure worker process died (exit code {p.exitcode}) before it had drawn "
                                      "its figures.")

        with style():
            while (i := _next(counter, len(order))) is not None:
                try:
                    _render_one(jobs, order[i], folder, dpi)
                except Exception as exc:
                    raise FigureError(f"Figure '{order[i]}' could not be rendered: {type(exc).__name__}: "
                                      f"{exc}") from exc
                done.add(order[i])
                collect(0)
        while pending:
            collect(timeout_s)
        if done != set(names):  # every figure taken was reported; a guard, not an expected path
            raise FigureError(f"Figures not rendered: {sorted(set(names) - done)}")
        return names
    finally:
        _FORKED = None
        for p in procs:
            if p.is_alive():
                p.terminate()
            p.join(timeout=5)
            if p.is_alive():
                p.kill()
                p.join()
        for c in conns:
            c.close()


def sobol_bars(gsa, aggregation: str = "gamboa"):
    """Workspace-aggregated Sobol S1 and ST with bootstrap intervals, both models,
    one panel per output. ``gsa`` is the gsa.csv frame."""
    df = gsa[(gsa["method"] == "sobol") & (gsa["aggregation"] == aggregation)]
    outputs = list(dict.fromkeys(df["output"]))
    models = list(dict.fromkeys(df["model"]))
    fig, axes = _subplots(len(outputs), 1, figsize=(11, 2.9 * len(outputs)), squeeze=False)
    combos = [(m, i) for m in models for i in ("S1", "ST")]
    width = 0.8 / len(combos)
    for ax, out in zip(axes[:, 0], outputs):
        sub = df[df["output"] == out]
        srcs = list(dict.fromkeys(sub["source"]))
        xpos = np.arange(len(srcs))
        errors = []
        for c, (m, idx) in enumerate(combos):
            s = sub[(sub["model"] == m) & (sub["index"] == idx)].set_index("source").loc[srcs]
            _bars(ax, xpos + (c - (len(combos) - 1) / 2) * width, s["value"], width, err=s["conf"], errors=errors,
                  facecolor=MODEL_COLORS.get(m, "#555555"), alpha=1.0 if idx == "ST" else 0.55, label=f"{m} {idx}")
        _error_bars(ax, errors, capsize=2)
        _set_ticks(ax.xaxis, xpos, srcs, rotation=45)
        ax.set_ylabel(f"Sobol index ({out})")
        ax.set_ylim(bottom=0)
        ax.grid(axis="y", alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    leg = fig.legend(handles, labels, fontsize=FONT, ncol=len(combos), loc="upper center")
    st = fig.suptitle(f"Sobol indices of the exact error, workspace-aggregated ({aggregation}); bars: 95 % "
                      f"bootstrap intervals", fontsize=FONT + 1)
    _fit(fig, top=[st, leg])
    return fig


def dominant_map(results, workspace, output: str = "norm", index: str = "ST"):
    """Workspace map of the source with the largest Sobol index, one panel per model."""
    if not workspace.is_map:
        raise ValueError("dominant_map needs a two-dimensional workspace grid.")
    nx, nz = workspace.grid_shape
    c0, c1 = workspace.map_columns()
    fig, axes = _subplots(1, len(results), figsize=(min(5.4 * len(results), MAX_WIDTH_IN), 3.6), squeeze=False)
    P = workspace.points
    ext = [P[:, c0].min(), P[:, c0].max(), P[:, c1].max(), P[:, c1].min()]
    cmap = matplotlib.colormaps.get_cmap("tab20")
    for ax, res in zip(axes[0], results):
        k = list(res.outputs).index(output)
        S = res.per_pose[f"sobol_{index}"][:, k, :]
        dom = np.where(np.isnan(S).all(axis=1), -1, np.nanargmax(np.nan_to_num(S, nan=-1.0), axis=1))
        img = dom.reshape(nx, nz).T
        ax.imshow(img, extent=ext, aspect="auto", cmap=cmap, vmin=0, vmax=19, interpolation="nearest")
        present = sorted(set(dom.tolist()) - {-1})
        handles = [Rectangle((0, 0), 1, 1, color=cmap(j)) for j in present]
        ax.legend(handles, [res.sources[j] for j in present], fontsize=FONT, loc="upper left",
                  bbox_to_anchor=(1.01, 1.0), title="dominant", title_fontsize=FONT)
        ax.set_title(f"{res.model}: argmax {index} of {output}", fontsize=FONT)
        ax.set_xlabel("x [mm]")
        ax.set_ylabel("z [mm] (down)")
    _fit(fig)
    return fig


def error_histograms(design_results, labels=None, spec_mm=None):
    """Exact error norm of sampled machines vs the linear prediction ||J δP||,
    at the centre point and the worst point, per model (baseline tolerances).

    The worst point is the representative point with the largest P95 of the
    exact error norm (:func:`kinsens.compare.worst.worst_index`, the one
    definition of the worst pose). Every panel marks the P95 (dashed) and,
    when given, the spec ``spec_mm`` (solid red).
    """
    from kinsens.compare.worst import worst_index

    fig, axes = _subplots(len(design_results), 2, figsize=(MAX_WIDTH_IN, 3.2 * len(design_results)), squeeze=False)
    for row, res in zip(axes, design_results):
        smp = res.baseline_samples
        p95 = (res.p95["baseline"] if res.p95 is not None
               else np.nanpercentile(smp["norm"], 95, axis=1))
        worst = worst_index(p95, labels=res.labels)
        for ax, p in zip(row, (0, worst)):
            exact, lin = smp["norm"][p], smp["linear_norm"][p]
            top = np.nanmax([np.nanmax(exact), lin.max()] + ([spec_mm] if spec_mm else []))
            bins = np.linspace(0, top * 1.02, 50)
            ax.hist(exact[np.isfinite(exact)], bins=bins, histtype="stepfilled", alpha=0.6,
                    color=MODEL_COLORS.get(res.model), label="exact FK")  # one polygon, not a patch per bin
            ax.hist(lin, bins=bins, histtype="step", color="k", label="linear ||J δP||")
            q = float(np.nanpercentile(exact, 95))
            ax.axvline(q, color="k", ls="--", lw=1.0, label=f"P95 {q:.3g} mm")
            if spec_mm:
                ax.axvline(spec_mm, color="#b3261e", lw=1.4, label=f"spec {spec_mm:g} mm")
            what = "centre" if p == 0 else "worst: largest P95"
            ax.set_title(f"{res.model}, {res.labels[p]} ({what})", fontsize=10)
            ax.set_xlabel("error norm [mm]", fontsize=10)
            ax.set_ylabel("machines", fontsize=10)
            ax.tick_params(labelsize=9)
            ax.legend(fontsize=FONT, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # off the bins
    _fit(fig)
    return fig


# --------------------------------------------------------------------------- #
# ranking comparison, design review and convergence figures (issue 4)
# --------------------------------------------------------------------------- #
__all__ += ["rank_chart", "agreement_heatmap", "tornado", "p95_map", "stack_plot", "convergence_plot",
            "report_figures"]


def _panels(n, ax, figsize, nrows=None):
    """``n`` axes: a new figure, or ``ax`` (one axes, or a sequence of ``n``) on an existing one."""
    if ax is None:
        nrows = nrows or 1
        fig, axes = _subplots(nrows, int(np.ceil(n / nrows)), figsize=figsize, squeeze=False)
        axes = list(axes.flat)
        for a in axes[n:]:
            a.axis("off")
        return fig, axes[:n]
    axes = list(np.atleast_1d(ax))
    if len(axes) != n:
        raise ValueError(f"The 'ax' parameter must hold {n} axes (one per model). Got {len(axes)} instead.")
    return axes[0].figure, axes


def rank_chart(ranking, ax=None):
    """Rank comparison across methods: one heatmap per model.

    Rows are the sources (grouped by unit group, ordered by their mean rank
    over the methods), columns the ranking methods. The paper's G/VG columns
    show the rank within the unit group (they mix units); every other column
    the rank over all sources (one scale), as the vital sets are chosen. A
    ``=`` marks a tie (tied sources share one place), a ``?`` and a missing
    frame an entry that is not statistically resolved (its interval overlaps
    a source outside its tie group); ``–`` a missing score. ``ranking`` is
    the ranking.csv frame.
    """
    from kinsens.compare.scores import unit_group_method

    models = list(dict.fromkeys(ranking["model"]))
    methods = list(dict.fromkeys(ranking["method"]))
    n_src = ranking["source"].nunique()
    cell = min(0.62, (MAX_WIDTH_IN - 3.0) / max(len(methods), 1))
    fig, axes = _panels(len(models), ax, (cell * len(methods) + 3.0, (0.34 * n_src + 1.6) * len(models)),
                        nrows=len(models))
    cmap = matplotlib.colormaps.get_cmap("viridis").with_extremes(bad="#dddddd")
    ranking = ranking.assign(shown=np.where([unit_group_method(m) for m in ranking["method"]],
                                            ranking["rank_in_group"], ranking["rank"]))
    for a, m in zip(axes, models):
        sub = ranking[ranking["model"] == m]
        order = (sub.groupby(["group", "source"], sort=False)["shown"].mean().reset_index())
        group_order = {g: i for i, g in enumerate(dict.fromkeys(sub["group"].sort_values(key=lambda s: s != "linear")))}
        order["g"] = order["group"].map(group_order)
        order = order.sort_values(["g", "shown", "source"], kind="stable")
        srcs = list(order["source"])
        piv = sub.pivot_table(index="source", columns="method", values="shown", aggfunc="first")
        piv = piv.reindex(index=srcs, columns=methods)
        res = sub.pivot_table(index="source", columns="method", values="resolved", aggfunc="first")
        res = res.reindex(index=srcs, columns=methods)
        tie = sub.pivot_table(index="source", columns="method", values="tied", aggfunc="first")
        tie = tie.reindex(index=srcs, columns=methods)
        vals = piv.to_numpy(dtype=float)
        vmax = np.nanmax(vals) if np.isfinite(vals).any() else 1.0
        _cells(a, np.ma.masked_invalid(vals), cmap=cmap, vmin=1, vmax=max(vmax, 2))
        frames = []
        for i in range(len(srcs)):
            for j in range(len(methods)):
                v = vals[i, j]
                if not np.isfinite(v):
                    a.text(j, i, "–", ha="center", va="center", fontsize=9, color="k")
                    continue
                ok = bool(res.iat[i, j]) if res.iat[i, j] == res.iat[i, j] else False
                tied = bool(tie.iat[i, j]) if tie.iat[i, j] == tie.iat[i, j] else False
                frac = (v - 1) / max(vmax - 1, 1)
                a.text(j, i, f"{int(v)}{'=' if tied else ''}{'' if ok else '?'}", ha="center", va="center",
                       fontsize=9, color="white" if frac < 0.55 else "black", fontweight="bold" if ok else "normal")
                if ok:  # resolved entries framed; unresolved ones carry the '?'
                    frames.append(Rectangle((j - 0.5, i - 0.5), 1, 1))
        a.add_collection(PatchCollection(frames, facecolor="none", edgecolor="k", linewidth=1.4), autolim=False)
        groups = list(order["group"])
        for i in range(1, len(groups)):
            if groups[i] != groups[i - 1]:
                a.axhline(i - 0.5, color="k", lw=1.5)
        labels = [f"{meth} (in group)" if unit_group_method(meth) else meth for meth in methods]
        _set_ticks(a.xaxis, range(len(methods)), labels, rotation=45, ha="right", fontsize=9)
        _set_ticks(a.yaxis, range(len(srcs)), [f"{s} ({g[:3]})" for s, g in zip(srcs, groups)], fontsize=9)
        a.set_title(f"{m}: rank (1 = most important; G/VG within the unit group, others over all sources; "
                    f"'=' tie, '?' not resolved)", fontsize=9)
    if ax is None:
        _fit(fig)
    return fig


def agreement_heatmap(agreement, ax=None):
    """Kendall τ between the rankings of every (model, method) pair.

    ``agreement`` is the agreement.csv frame (one row per unordered pair);
    the matrix is symmetric with a unit diagonal; blank cells are undefined
    (constant ranking).
    """
    combos = list(dict.fromkeys(list(zip(agreement["model_a"], agreement["method_a"]))
                                + list(zip(agreement["model_b"], agreement["method_b"]))))
    model_order = {m: i for i, m in enumerate(dict.fromkeys(c[0] for c in combos))}
    combos = sorted(combos, key=lambda c: model_order[c[0]])  # stable: methods keep their order
    idx = {c: i for i, c in enumerate(combos)}
    n = len(combos)
    M = np.full((n, n), np.nan)
    np.fill_diagonal(M, 1.0)
    for r in agreement.itertuples():
        i, j = idx[(r.model_a, r.method_a)], idx[(r.model_b, r.method_b)]
        M[i, j] = M[j, i] = r.kendall_tau
    cell = min(0.5, (MAX_WIDTH_IN - 3.0) / max(n, 1))  # inches per cell: the figure fits the report column
    own = ax is None
    if own:
        fig, ax = _subplots(figsize=(cell * n + 3.0, cell * n + 2.6))
    else:
        fig = ax.figure
    cmap = matplotlib.colormaps.get_cmap("RdBu").with_extremes(bad="#eeeeee")
    im = _cells(ax, np.ma.masked_invalid(M), cmap=cmap, vmin=-1, vmax=1)
    ax.set_aspect("equal")
    fmt = "{:.2f}" if cell >= 0.45 else "{:.1f}"  # what fits a cell at FONT
    if n <= 30:  # the lower triangle carries the numbers (the matrix is symmetric)
        for i in range(n):
            for j in range(i):
                if np.isfinite(M[i, j]):
                    ax.text(j, i, fmt.format(M[i, j]), ha="center", va="center", fontsize=FONT,
                            color="white" if abs(M[i, j]) > 0.6 else "black")
    models = [c[0] for c in combos]
    for i in range(1, n):
        if models[i] != models[i - 1]:
            ax.axhline(i - 0.5, color="k", lw=1.2)
            ax.axvline(i - 0.5, color="k", lw=1.2)
    labels = [f"{m} · {meth}" for m, meth in combos]
    _set_ticks(ax.xaxis, range(n), labels, rotation=60, ha="right", fontsize=FONT)
    _set_ticks(ax.yaxis, range(n), labels, fontsize=FONT)
    cb = fig.colorbar(im, cax=ax.inset_axes([1.04, 0.0, 0.04, 1.0]))
    cb.set_label("Kendall τ (tau-b)", fontsize=FONT)
    cb.ax.tick_params(labelsize=FONT)
    ax.set_title("Agreement of the rankings: Kendall τ of every (model, method) pair", fontsize=FONT + 1)
    if own:
        _fit(fig)
        _crop_to_box(fig, ax)
    return fig


def _crop_to_box(fig, ax, pad=LAYOUT_PAD) -> None:
    """The square cells of ``ax``, its only panel, leave part of its slot empty (the box is centred in it): the
    figure loses that height (or width), the slot becomes the box, and the decorations, placed by the box, keep
    their place: margins of ``pad`` plus their reach beyond the box."""
    ax.apply_aspect()
    pos, slot = ax.get_position(), ax.get_position(original=True)
    W, H = fig.get_size_inches()
    w, h = pos.width * W, pos.height * H
    dw, dh = (slot.width - pos.width) * W, (slot.height - pos.height) * H
    if dw < 0.01 and dh < 0.01:
        return
    left, right, bottom, top = (pad + e for e in _extents(ax, w, h))
    W2 = left + w + right if dw >= 0.01 else W
    H2 = bottom + h + top if dh >= 0.01 else H
    fig.set_size_inches(W2, H2)
    x0 = left if dw >= 0.01 else pos.x0 * W
    y0 = bottom if dh >= 0.01 else pos.y0 * H
    fig.subplots_adjust(left=x0 / W2, right=(x0 + w) / W2, bottom=y0 / H2, top=(y0 + h) / H2)


def tornado(contributors, ax=None):
    """Contributor chart at the worst pose of each model (design review).

    Horizontal bars, sorted: the Sobol total index of the error norm with its
    bootstrap half-width, and beside it the linearised variance contribution
    (error components jointly). ``contributors`` is the contributors.csv frame.

    The two are different quantities and the axis says so: the linear
    contributions are shares of the error variance (they sum to 1), the Sobol
    total indices are not (each counts the interactions it takes part in, so
    they sum to 1 or more); their sum is printed in the legend.
    """
    models = list(dict.fromkeys(contributors["model"]))
    n_src = contributors["source"].nunique()
    fig, axes = _panels(len(models), ax, (min(5.5 * len(models), MAX_WIDTH_IN), 0.34 * n_src + 2.4))
    has_sobol = "sobol_ST_norm" in contributors
    for a, m in zip(axes, models):
        sub = contributors[contributors["model"] == m]
        key = "sobol_ST_norm" if has_sobol else "linear"
        sub = sub.assign(_k=-sub[key].to_numpy(dtype=float)).sort_values(["_k", "source"]).iloc[::-1]
        y = np.arange(len(sub))
        h = 0.4 if has_sobol else 0.7
        if has_sobol:
            err = sub["sobol_ST_norm_conf"].to_numpy(dtype=float)
            total = float(np.nansum(sub["sobol_ST_norm"].to_numpy(dtype=float)))
            _bars(a, y + h / 2, sub["sobol_ST_norm"], h, err=np.nan_to_num(err), capsize=2, horizontal=True,
                  facecolor=MODEL_COLORS.get(m, "#555555"),
                  label=f"Sobol ST of the error norm (± half-width); sum {total:.2f}, not a share")
        lin_total = float(np.nansum(sub["linear"].to_numpy(dtype=float)))
        _bars(a, y - h / 2 if has_sobol else y, sub["linear"], h, horizontal=True, facecolor="#aaaaaa",
              edgecolor="k", linewidth=0.4,
              label=f"linear share of the variance J²σ²/ΣJ²σ² (components); sum {lin_total:.2f}")
        _set_ticks(a.yaxis, y, sub["source"], fontsize=9)
        a.tick_params(axis="x", labelsize=9)
        a.set_xlim(left=0)
        a.axvline(0, color="k", lw=0.6)
        a.grid(axis="x", alpha=0.3)
        a.set_xlabel("Sobol total index ST (not additive) / linear variance share" if has_sobol
                     else "linear share of the error variance", fontsize=9)
        a.set_title(f"{m}: contributors at the worst pose {sub['pose'].iloc[0]}", fontsize=9)
        a.legend(fontsize=FONT, loc="upper center", bbox_to_anchor=(0.5, -0.1 - 0.5 / (0.34 * n_src + 2.6)),
                 framealpha=0.9)
    _fit(fig)
    return fig


def _grid_coords(workspace):
    nx, nz = workspace.grid_shape
    c0, c1 = workspace.map_columns()
    P = np.asarray(workspace.points)
    return P[:, c0].reshape(nx, nz), P[:, c1].reshape(nx, nz)


def p95_map(review, workspace, ax=None):
    """P95 error norm over the rectangular workspace, per model, with the spec
    contour (``p95 = spec_mm``) and the worst pose marked. ``review`` is the
    design_review.csv frame."""
    if not workspace.is_map:
        raise ValueError("p95_map needs a two-dimensional workspace grid.")
    X, Z = _grid_coords(workspace)
    models = list(dict.fromkeys(review["model"]))
    fig, axes = _panels(len(models), ax, (min(5.4 * len(models), MAX_WIDTH_IN), 4.2))
    labels = list(workspace.labels)
    for a, m in zip(axes, models):
        sub = review[review["model"] == m].set_index("pose")
        p95 = sub["p95_mm"].reindex(labels).to_numpy(dtype=float).reshape(X.shape)
        spec = float(sub["spec_mm"].iloc[0])
        im = a.pcolormesh(X, Z, p95, shading="nearest", cmap="magma_r")
        fig.colorbar(im, cax=a.inset_axes([1.04, 0.0, 0.05, 1.0]), label="P95 error norm [mm]")
        finite = p95[np.isfinite(p95)]
        if X.shape[0] > 1 and X.shape[1] > 1 and finite.size and finite.min() < spec < finite.max():
            cs = a.contour(X, Z, p95, levels=[spec], colors="cyan", linewidths=1.5)
            a.clabel(cs, fmt=f"spec {spec:g} mm", fontsize=FONT)
        worst = sub[sub["worst"].astype(bool)]
        if len(worst):
            w = labels.index(worst.index[0])
            c0, c1 = workspace.map_columns()
            a.plot(np.asarray(workspace.points)[w, c0], np.asarray(workspace.points)[w, c1], marker="X", ms=12,
                   color="cyan", mec="k", ls="none",
                   label=f"worst pose: largest P95 = {worst['p95_mm'].iloc[0]:.3g} mm")
            a.legend(fontsize=9, loc="upper center", bbox_to_anchor=(0.5, -0.18), framealpha=0.9)
        where = "everywhere above" if finite.size and finite.min() >= spec else (
            "everywhere below" if finite.size and finite.max() <= spec else "contour at")
        a.set_title(f"{m}: P95 of the error norm (spec {spec:g} mm: {where})", fontsize=9)
        a.set_xlabel("x [mm]")
        a.set_ylabel("z [mm] (down)")
        if not a.yaxis_inverted():
            a.invert_yaxis()
    _fit(fig)
    return fig


def convergence_plot(convergence, output=None, index="ST", k=None, ax=None, gsa=None):
    """Aggregated Sobol index versus the base sample size N (log2 axis), one
    panel per model, one line per source; the dashed line marks the N from
    which the top-``k`` set no longer changes (:func:`convergence_stability`).

    With ``gsa`` (the gsa.csv frame) the top-``k`` sources carry a band of the
    95 % bootstrap half-width: the half-width of the full design (gsa.csv,
    ``conf``) scaled by √(N_max / N), the 1/√N law of a Monte-Carlo estimate
    (convergence.csv itself has no intervals).

    ``output`` defaults to the joint components output (e.g. ``"xz"``) when
    convergence.csv has it, else the error norm.
    """
    output = output or convergence_output(convergence)
    df = convergence[(convergence["output"] == output) & (convergence["index"] == index)]
    stab = convergence_stability(convergence, output, index, k).set_index("model")
    models = [m for m in dict.fromkeys(df["model"]) if m in stab.index]  # a model with no defined index: no panel
    if not models:
        raise ValueError("convergence_plot: no Sobol index is defined at any N in 'convergence' (every value NaN).")
    fig, axes = _panels(len(models), ax, (min(5.5 * len(models), MAX_WIDTH_IN), 5.2))
    cmap = matplotlib.colormaps.get_cmap("tab20")
    conf = None
    if gsa is not None:
        g = gsa[(gsa["method"] == "sobol") & (gsa["output"] == output) & (gsa["index"] == index)
                & (gsa["aggregation"] == "gamboa") & (gsa.get("poses", "workspace") == "workspace")]
        conf = g.set_index(["model", "source"])["conf"]
    for a, m in zip(axes, models):
        sub = df[df["model"] == m]
        srcs = list(dict.fromkeys(sub["source"]))
        n_max = sub["N"].max()
        final = sub[sub["N"] == n_max].set_index("source")["value"]
        top = set(final.reset_index().assign(_k=lambda x: -x["value"]).sort_values(["_k", "source"])
                  ["source"].iloc[: int(stab.loc[m, "k"])])
        for j, s in enumerate(srcs):
            line = sub[sub["source"] == s].sort_values("N")
            a.plot(line["N"], line["value"], "o-" if s in top else ".-", color=cmap(j % 20), ms=4 if s in top else 3,
                   lw=1.6 if s in top else 0.8, label=s)
            h = conf.get((m, s), np.nan) if conf is not None and s in top else np.nan
            if np.isfinite(h) and h > 0:
                n = line["N"].to_numpy(dtype=float)
                half = h * np.sqrt(n_max / n)
                a.fill_between(n, line["value"] - half, line["value"] + half, color=cmap(j % 20), alpha=0.18, lw=0)
        a.set_xscale("log", base=2)
        n_stab = int(stab.loc[m, "N_topk_stable"])
        a.axvline(n_stab, color="k", ls="--", lw=0.8)
        right = n_stab >= n_max / 2
        a.annotate(f"top-{int(stab.loc[m, 'k'])} fixed from N = {n_stab}", (n_stab, 1.0),
                   xycoords=("data", "axes fraction"), xytext=(-3 if right else 3, -10), textcoords="offset points",
                   fontsize=FONT, ha="right" if right else "left")
        a.set_xlabel("base sample size N (sub-samples of the same design)")
        a.set_ylabel(f"aggregated Sobol {index} ({output})")
        a.set_title(f"{m}: Sobol {index} of '{output}' vs N" + ("; bands: 95 % half-width × √(N_max/N)"
                                                                if conf is not None else ""), fontsize=FONT)
        a.grid(alpha=0.3)
        a.legend(fontsize=FONT, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.2), columnspacing=0.8,
                 handlelength=1.2)
    _fit(fig)
    return fig


def stack_plot(stack, spec_mm=None, ax=None):
    """Worst case, RSS, +t and Monte-Carlo P95 of the error norm at every workspace pose, per model.

    Poses are sorted by the Monte-Carlo P95 (or by the worst case without a
    Monte-Carlo run). ``stack`` is the tolerance_stack.csv frame.
    """
    models = list(dict.fromkeys(stack["model"]))
    fig, axes = _panels(len(models), ax, (min(5.5 * len(models), MAX_WIDTH_IN), 4.4))
    lines = (("worst_case_norm_mm", "worst case (box)", "#b3261e", "-"), ("plus_t_norm_mm", "+t on every source",
             "#7f7f7f", ":"), ("rss_norm_mm", "RSS √Σ(J t)²", "#1f5fa8", "--"),
             ("mc_p95_mm", "Monte-Carlo P95 (exact)", "k", "-"))
    for a, m in zip(axes, models):
        sub = stack[stack["model"] == m]
        key = "mc_p95_mm" if sub["mc_p95_mm"].notna().any() else "worst_case_norm_mm"
        sub = sub.assign(_k=sub[key].to_numpy(dtype=float)).sort_values(["_k", "pose"])
        x = np.arange(len(sub))
        for col, label, color, ls in lines:
            v = sub[col].to_numpy(dtype=float)
            if np.isfinite(v).any():
                a.plot(x, v, ls=ls, color=color, lw=1.8 if col == "mc_p95_mm" else 1.3, label=label)
        if spec_mm:
            a.axhline(spec_mm, color="#2ca02c", lw=1.4, label=f"spec {spec_mm:g} mm")
        a.set_ylim(bottom=0)
        a.set_xlabel(f"workspace pose (sorted by {'Monte-Carlo P95' if key == 'mc_p95_mm' else 'worst case'})",
                     fontsize=FONT)
        a.set_ylabel("error norm [mm]", fontsize=FONT)
        a.tick_params(labelsize=FONT)
        a.set_title(f"{m}: tolerance stacks over the workspace", fontsize=FONT + 1)
        a.grid(alpha=0.3)
        a.legend(fontsize=FONT, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2)
    _fit(fig)
    return fig


def report_figure_jobs(ctx) -> dict:
    """Builders of the ranking, design-review and convergence figures (those whose data exist)."""
    jobs = {}
    f = ctx.frames
    k = int(np.count_nonzero(ctx.vital_mask)) if ctx.vital_mask is not None else None
    if "ranking" in f and len(f["ranking"]):
        jobs["fig_rank_chart"] = lambda: rank_chart(f["ranking"])
    if "agreement" in f and len(f["agreement"]):
        jobs["fig_agreement"] = lambda: agreement_heatmap(f["agreement"])
    if "contributors" in f and len(f["contributors"]):
        jobs["fig_tornado"] = lambda: tornado(f["contributors"])
    if "tolerance_stack" in f and len(f["tolerance_stack"]):
        jobs["fig_tolerance_stack"] = lambda: stack_plot(f["tolerance_stack"], ctx.spec.spec_mm)
    if "design_review" in f and len(f["design_review"]) and ctx.workspace.is_map:
        jobs["fig_p95_map"] = lambda: p95_map(f["design_review"], ctx.workspace)
    if "convergence" in f and np.isfinite(f["convergence"]["value"].to_numpy(dtype=float)).any():
        n_src = f["convergence"]["source"].nunique()
        jobs["fig_convergence"] = lambda: convergence_plot(f["convergence"], k=min(k, n_src) if k else None,
                                                           gsa=f.get("gsa"))
    return jobs


def report_figures(ctx) -> dict:
    """The ranking, design-review and convergence figures of a study (built now)."""
    return {name: build() for name, build in report_figure_jobs(ctx).items()}


# --------------------------------------------------------------------------- #
# calibration figures (issue 10)
# --------------------------------------------------------------------------- #
__all__ += ["calibration_errors", "calibration_figure_jobs", "calibration_gsa_plot", "calibration_spectrum",
            "calibration_sweep_plot"]

ARCSEC_PER_RAD = 180.0 / np.pi * 3600.0


def _same_curves(frame, models, key, value):
    """True when every model's ``value`` column equals the first model's (within 1e-9, relative)."""
    first = frame[frame["model"] == models[0]].sort_values(key)[value].to_numpy(dtype=float)
    for m in models[1:]:
        other = frame[frame["model"] == m].sort_values(key)[value].to_numpy(dtype=float)
        if other.shape != first.shape or not np.allclose(other, first, rtol=1e-9, atol=0.0):
            return False
    return True


def calibration_spectrum(spectrum, thresholds=None, ax=None):
    """Singular values of the scaled identification Jacobian (log scale), one line per model, the rank
    threshold dashed. ``spectrum`` is the calibration_singular_values.csv frame; ``thresholds`` maps a model
    to its absolute threshold (default: ``1e-8`` times the largest singular value, the default of
    :func:`kinsens.calibration.analyse`)."""
    models = list(dict.fromkeys(spectrum["model"]))
    same = _same_curves(spectrum, models, "index", "singular_value")
    shown = models[:1] if same else models
    own = ax is None
    if own:
        fig, ax = _subplots(figsize=(min(MAX_WIDTH_IN, 8.5), 4.2))
    else:
        fig = ax.figure
    markers = ("o", "x", "s", "^")
    for i, m in enumerate(shown):
        sub = spectrum[spectrum["model"] == m].sort_values("index")
        sv = sub["singular_value"].to_numpy(dtype=float)
        in_rank = sub["in_rank"].astype(str).str.lower().isin(("true", "1")).to_numpy()
        rank = int(in_rank.sum())
        floor = 1e-20 * float(np.nanmax(sv)) if len(sv) else np.finfo(float).tiny
        y = np.maximum(sv, floor)  # rounding-level values drawn at the bottom of the axis
        if (sv < floor).any():
            ax.annotate(f"{int((sv < floor).sum())} below {floor:.1g} drawn here", (float(sub['index'].iloc[-1]),
                        floor), xytext=(-4, 6), textcoords="offset points", ha="right", fontsize=FONT)
        label = " = ".join(models) if same else m
        color = MODEL_COLORS.get(m, "#555555")
        ax.semilogy(sub["index"], y, marker=markers[i % 4], ls="-", lw=1.0, ms=4, color=color,
                    label=f"{label}: rank {rank} of {len(sv)}")
        thr = (thresholds or {}).get(m, 1e-8 * float(np.nanmax(sv)) if len(sv) else np.nan)
        if np.isfinite(thr) and thr > 0:
            ax.axhline(thr, color=color, ls="--", lw=1.0, label=f"rank threshold {thr:.2g} ({label})")
        if 0 < rank < len(sv):
            ax.axvline(rank + 0.5, color=color, ls=":", lw=1.0)
    ax.set_xlabel("singular value index (descending)", fontsize=FONT)
    ax.set_ylabel("singular value (noise σ per tolerance σ)", fontsize=FONT)
    ax.tick_params(labelsize=FONT)
    ax.grid(alpha=0.3, which="both")
    ax.set_title("Spectrum of the scaled identification Jacobian W J S", fontsize=FONT + 1)
    ax.legend(fontsize=FONT, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # off the spectrum
    if own:
        _fit(fig)
    return fig


def _group_scale(unit):
    """Display factor and unit of an output group: rad shown in arcsec."""
    return (ARCSEC_PER_RAD, "arcsec") if unit == "rad" else (1.0, unit)


def calibration_errors(calibration):
    """Error before and after the simulated calibration, per output group (one panel each): mean, RMS, P95
    and max of the error norm over the workspace poses and machines, every model. Log scale.
    ``calibration`` is the calibration.csv frame (orientation shown in arcsec)."""
    groups = list(dict.fromkeys(calibration["group"]))
    models = list(dict.fromkeys(calibration["model"]))
    stats = ("mean", "rms", "p95", "max")
    fig, axes = _subplots(1, len(groups), figsize=(min(5.4 * len(groups), MAX_WIDTH_IN), 4.2), squeeze=False)
    combos = [(m, s) for m in models for s in ("before", "after")]
    width = 0.8 / len(combos)
    xpos = np.arange(len(stats))
    for ax, g in zip(axes[0], groups):
        sub = calibration[calibration["group"] == g]
        factor, unit = _group_scale(str(sub["unit"].iloc[0]))
        for c, (m, stage) in enumerate(combos):
            row = sub[(sub["model"] == m) & (sub["stage"] == stage)]
            if not len(row):
                continue
            vals = np.array([float(row[s].iloc[0]) * factor for s in stats])
            _bars(ax, xpos + (c - (len(combos) - 1) / 2) * width, vals, width,
                  facecolor=MODEL_COLORS.get(m, "#555555"), alpha=1.0 if stage == "before" else 0.45,
                  edgecolor="k", linewidth=0.4, label=f"{m} {stage}")
        ax.set_yscale("log")
        vals = sub[list(stats)].to_numpy(dtype=float) * factor
        low = vals[np.isfinite(vals) & (vals > 0)]
        if low.size:  # every bar visibly above the axis bottom
            ax.set_ylim(bottom=float(low.min()) / 3)
        _set_ticks(ax.xaxis, xpos, ["mean", "RMS", "P95", "max"])
        ax.set_ylabel(f"{g} error norm [{unit}]", fontsize=FONT)
        ax.tick_params(labelsize=FONT)
        ax.grid(axis="y", alpha=0.3, which="both")
        ax.set_title(f"{g}: before / after calibration", fontsize=FONT + 1)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    leg = fig.legend(handles, labels, fontsize=FONT, ncol=len(combos), loc="upper center")
    _fit(fig, top=[leg])
    return fig


def calibration_sweep_plot(sweep, stat="rms"):
    """Residual after calibration versus the number of measurement poses (log-log), one line per noise level,
    one panel per output group; dotted: the error before calibration. ``sweep`` is the calibration_sweep.csv
    frame (the first model when the models coincide, else one line style per model)."""
    groups = list(dict.fromkeys(sweep["group"]))
    models = list(dict.fromkeys(sweep["model"]))
    same = _same_curves(sweep.assign(_k=sweep["n_poses"].astype(str) + sweep["noise_mm"].astype(str)
                                     + sweep["group"]), models, "_k", stat) if len(models) > 1 else True
    shown = models[:1] if same else models
    noises = sorted(dict.fromkeys(sweep["noise_mm"].astype(float)))
    cmap = matplotlib.colormaps.get_cmap("viridis")
    styles = ("-", "--", "-.", ":")
    fig, axes = _subplots(1, len(groups), figsize=(min(5.4 * len(groups), MAX_WIDTH_IN), 4.4), squeeze=False)
    for ax, g in zip(axes[0], groups):
        sub = sweep[sweep["group"] == g]
        factor, unit = _group_scale(str(sub["unit"].iloc[0]))
        for mi, m in enumerate(shown):
            sm = sub[sub["model"] == m]
            for k, nz in enumerate(noises):
                line = sm[np.isclose(sm["noise_mm"].astype(float), nz)].sort_values("n_poses")
                nr = float(line["noise_rad"].iloc[0]) * ARCSEC_PER_RAD if len(line) else np.nan
                lab = f"noise {nz:g} mm, {nr:.3g} arcsec" + ("" if len(shown) == 1 else f" ({m})")
                ax.plot(line["n_poses"], line[stat] * factor, marker="o", ms=4, ls=styles[mi % 4],
                        color=cmap(k / max(len(noises) - 1, 1) * 0.85), label=lab)
            before = float(sm["rms_before"].max()) * factor
            ax.axhline(before, color="k", ls=":", lw=1.0, label=f"RMS before {before:.3g} {unit}"
                       + ("" if len(shown) == 1 else f" ({m})"))
        ax.set_xscale("log")
        ax.set_yscale("log")
        ns = sorted(dict.fromkeys(sub["n_poses"].astype(int)))
        _set_ticks(ax.xaxis, ns, [str(n) for n in ns])
        ax.set_xlabel("measurement poses", fontsize=FONT)
        ax.set_ylabel(f"{stat.upper()} residual, {g} [{unit}]", fontsize=FONT)
        ax.tick_params(labelsize=FONT)
        ax.grid(alpha=0.3, which="both")
        ax.set_title(f"{g}: residual vs poses and noise" + (f" ({' = '.join(models)})" if same and len(models) > 1
                                                             else ""), fontsize=FONT + 1)
        ax.legend(fontsize=FONT, loc="upper center", bbox_to_anchor=(0.5, -0.2))  # off the curves
    _fit(fig)
    return fig


def calibration_gsa_plot(gsa, model=None, top=20):
    """Total Sobol index (ST) of the error norm before (dark) and after calibration (light) per source, with
    the bootstrap half-widths, one panel per output group: what still matters on a calibrated machine.
    ``gsa`` is the calibration_gsa.csv frame; ``model`` (default: ``closed-loop`` if present, else the first);
    the ``top`` sources by their larger ST, and the measurement noise, are shown."""
    models = list(dict.fromkeys(gsa["model"]))
    model = model or ("closed-loop" if "closed-loop" in models else models[0])
    st = gsa[(gsa["model"] == model) & (gsa["index"] == "ST")]
    groups = list(dict.fromkeys(st["group"]))
    tabs = {g: st[st["group"] == g].pivot_table(index="source", columns="stage", values=["value", "conf"],
                                                 sort=False) for g in groups}
    n_show = max(min(top, len(t)) for t in tabs.values()) + 1
    fig, axes = _subplots(1, len(groups), figsize=(min(5.4 * len(groups), MAX_WIDTH_IN), 1.2 + 0.24 * n_show),
                          squeeze=False)
    for ax, g in zip(axes[0], groups):
        t = tabs[g]
        v = t["value"].reindex(columns=["before", "after"])
        c = t["conf"].reindex(columns=["before", "after"])
        order = v.drop(index="noise", errors="ignore").max(axis=1).fillna(0).sort_values(ascending=False)
        shown = list(order.index[:top]) + (["noise"] if "noise" in v.index else [])
        hidden = len(order) - min(top, len(order))
        y = np.arange(len(shown))[::-1]
        for k, (stage, alpha) in enumerate((("before", 1.0), ("after", 0.45))):
            _bars(ax, y + (0.2 if k == 0 else -0.2), v.loc[shown, stage].to_numpy(dtype=float), 0.4,
                  err=c.loc[shown, stage].to_numpy(dtype=float), horizontal=True, error_kw={"lw": 0.8},
                  facecolor=MODEL_COLORS.get(model, "#555555"), alpha=alpha, edgecolor="k", linewidth=0.4,
                  label=f"{stage} calibration")
        _set_ticks(ax.yaxis, y, shown)
        ax.set_xlabel(f"ST of the {g} error norm (Gamboa over the workspace)", fontsize=FONT)
        ax.tick_params(labelsize=FONT)
        ax.grid(axis="x", alpha=0.3)
        ax.set_xlim(left=0)
        ax.set_title(f"{g}, {model}" + (f" (top {top}; {hidden} smaller not shown)" if hidden else ""),
                     fontsize=FONT + 1)
        ax.legend(fontsize=FONT, loc="best", framealpha=0.9)
    _fit(fig)
    return fig


def calibration_figure_jobs(ctx) -> dict:
    """Builders of the calibration figures (only those whose frames exist)."""
    jobs = {}
    f = ctx.frames
    if "calibration_singular_values" in f and len(f["calibration_singular_values"]):
        thr = {}
        for key, res in (getattr(ctx, "results", None) or {}).items():
            ident = getattr(res, "identifiability", None) if key[0] == "calibration" else None
            if ident is not None:
                thr[key[1]] = float(ident.threshold)
        jobs["fig_calibration_spectrum"] = lambda: calibration_spectrum(f["calibration_singular_values"], thr)
    if "calibration" in f and len(f["calibration"]):
        jobs["fig_calibration_errors"] = lambda: calibration_errors(f["calibration"])
    if "calibration_sweep" in f and len(f["calibration_sweep"]):
        jobs["fig_calibration_sweep"] = lambda: calibration_sweep_plot(f["calibration_sweep"])
    if "calibration_gsa" in f and len(f["calibration_gsa"]):
        jobs["fig_calibration_gsa"] = lambda: calibration_gsa_plot(f["calibration_gsa"])
    return jobs


def allocation_bars(allocation, whatif, target_level=None):
    """The allocation (allocation.csv, allocation_whatif.csv): left, every source's tolerance after / before
    (log scale; below 1 tightened, above 1 loosened, the bound marked); right, cost against the verified yield
    of every what-if scenario, with the target."""
    fig, (ax, bx) = _subplots(1, 2, figsize=(MAX_WIDTH_IN, 4.2), gridspec_kw={"width_ratios": [1.6, 1.0]})
    a = allocation[allocation["bound"] != "fixed"]
    f = a["factor"].to_numpy(dtype=float)
    x = np.arange(len(a))
    _bars(ax, x, f - 1.0, 0.8, base=1.0, facecolor=np.where(f < 1, "#b3261e", "#1e7b34"), edgecolor="k",
          linewidth=0.4)
    for xi, fi, b in zip(x, f, a["bound"]):
        if b in ("lower", "upper"):
            ax.annotate(b, (xi, fi), ha="center", va="bottom" if fi >= 1 else "top", fontsize=FONT)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_yscale("log")
    _set_ticks(ax.xaxis, x, list(a["source"]), rotation=60, ha="right", fontsize=FONT)
    ax.set_ylabel("tolerance after / before", fontsize=FONT)
    ax.set_title(f"allocated tolerances ({a['model'].iloc[0]})", fontsize=FONT + 1)
    ax.tick_params(labelsize=FONT)
    ax.grid(axis="y", alpha=0.3, which="both")
    marks = {"initial": ("s", "#555555"), "top_k": ("o", "#1f5fa8"), "uniform": ("D", "#a87800"),
             "allocated": ("*", "#b3261e")}
    for sc, (m, col) in marks.items():
        sub = whatif[whatif["scenario"] == sc]
        if not len(sub):
            continue
        y = sub["yield"].to_numpy(dtype=float)
        err = np.vstack([y - sub["yield_lo"].to_numpy(dtype=float), sub["yield_hi"].to_numpy(dtype=float) - y])
        bx.errorbar(sub["cost"], 100 * y, yerr=100 * err, fmt=m, color=col, ms=11 if sc == "allocated" else 6,
                    capsize=2, lw=0.8, label=sc.replace("_", "-"))
        if sc == "top_k":
            for k, c, yy in zip(sub["k"], sub["cost"], y):
                bx.annotate(str(k), (c, 100 * yy), xytext=(4, -10), textcoords="offset points", fontsize=FONT)
    if target_level is not None:
        bx.axhline(100 * target_level, color="#b3261e", ls="--", lw=0.9, label=f"target {100 * target_level:g} %")
    bx.set_xlabel("cost (a + b / t summed)", fontsize=FONT)
    bx.set_ylabel("yield, smallest over the poses [%]", fontsize=FONT)
    bx.set_title("cost and verified yield", fontsize=FONT + 1)
    bx.tick_params(labelsize=FONT)
    bx.grid(alpha=0.3)
    bx.legend(fontsize=FONT, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    _fit(fig)
    return fig


# --------------------------------------------------------------------------- #
# Morris, eFAST / delta, and the mechanism sketch
# --------------------------------------------------------------------------- #
__all__ += ["morris_plot", "efast_delta_bars", "mechanism_sketch", "sketch_segments"]


def morris_plot(gsa, output: str = "norm"):
    """Morris μ*–σ plane of the error ``output`` (default the position norm), one panel per model.

    μ* (mean |elementary effect|) says how much a source moves the error, σ (spread of the effects) how much
    that effect depends on the other sources and the pose (interactions, non-linearity). Sources above the
    line σ = μ* act mostly through interactions. ``gsa`` is the gsa.csv frame (method ``morris``).
    """
    df = gsa[(gsa["method"] == "morris") & (gsa["output"] == output)]
    models = list(dict.fromkeys(df["model"]))
    fig, axes = _subplots(1, len(models), figsize=(min(5.4 * len(models), MAX_WIDTH_IN), 4.4), squeeze=False)
    for a, m in zip(axes[0], models):
        sub = df[df["model"] == m]
        mu = sub[sub["index"] == "mu_star"].set_index("source")["value"]
        sg = sub[sub["index"] == "sigma"].set_index("source")["value"].reindex(mu.index)
        a.scatter(mu, sg, s=22, color=MODEL_COLORS.get(m, "#555555"), zorder=3)
        top = float(np.nanmax(np.r_[mu.to_numpy(dtype=float), sg.to_numpy(dtype=float), 1e-300]))
        a.plot([0, top * 1.1], [0, top * 1.1], color="#888888", ls="--", lw=0.8)
        named = []  # the 8 largest effects named; sources at one spot (within 3 % of the axis) share a label
        for s in mu.sort_values(ascending=False, kind="stable").index[:8]:
            near = next((n for n in named if abs(mu[n[0]] - mu[s]) < 0.03 * top and abs(sg[n[0]] - sg[s]) < 0.03 * top),
                        None)
            near.append(s) if near is not None else named.append([s])
        for n in named:
            a.annotate(", ".join(n), (mu[n[0]], sg[n[0]]), xytext=(4, 3), textcoords="offset points", fontsize=FONT)
        a.set_xlim(0, top * 1.15)
        a.set_ylim(0, top * 1.15)
        a.set_xlabel(f"μ* of '{output}' [mm]")
        a.set_ylabel(f"σ of '{output}' [mm]")
        a.set_title(f"{m}: Morris screening (dashed: σ = μ*)", fontsize=FONT + 1)
        a.grid(alpha=0.3)
    _fit(fig)
    return fig


def efast_delta_bars(gsa, output: str = "norm"):
    """eFAST (S1, ST) and delta (δ) indices of the error ``output`` at the representative points (mean over the
    points), with their bootstrap half-widths, both models; one panel per method that ran."""
    df = gsa[gsa["method"].isin(["efast", "delta"]) & (gsa["output"] == output) & (gsa["aggregation"] == "mean")]
    methods = [m for m in ("efast", "delta") if (df["method"] == m).any()]
    models = list(dict.fromkeys(df["model"]))
    fig, axes = _subplots(len(methods), 1, figsize=(MAX_WIDTH_IN, 3.3 * len(methods) + 0.3), squeeze=False)
    for a, meth in zip(axes[:, 0], methods):
        sub = df[df["method"] == meth]
        idxs = ("S1", "ST") if meth == "efast" else ("delta",)
        srcs = list(dict.fromkeys(sub["source"]))
        xpos = np.arange(len(srcs))
        combos = [(m, i) for m in models for i in idxs]
        width = 0.8 / len(combos)
        errors = []
        for c, (m, idx) in enumerate(combos):
            s = sub[(sub["model"] == m) & (sub["index"] == idx)].set_index("source").reindex(srcs)
            _bars(a, xpos + (c - (len(combos) - 1) / 2) * width, s["value"], width, err=s["conf"].fillna(0),
                  errors=errors, facecolor=MODEL_COLORS.get(m, "#555555"), alpha=1.0 if idx != "S1" else 0.55,
                  label=f"{m} {'δ' if idx == 'delta' else idx}")
        _error_bars(a, errors, capsize=2)
        _set_ticks(a.xaxis, xpos, srcs, rotation=45)
        a.set_ylabel(f"{'eFAST' if meth == 'efast' else 'delta'} index ({output})")
        a.set_ylim(bottom=0)
        a.grid(axis="y", alpha=0.3)
        a.set_title(f"{'eFAST S1 (light) and ST' if meth == 'efast' else 'Borgonovo δ (moment-independent)'} of "
                    f"the error '{output}', mean over the representative points; bars: 95 % bootstrap intervals",
                    fontsize=FONT + 1)
        a.legend(fontsize=FONT, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    _fit(fig)
    return fig


def sketch_segments(mech, pose=None):
    """The nominal machine as line segments in task coordinates (mm): ``[(points (k, 3) or (k, 2), style)]``,
    ``style`` one of ``"link"``, ``"platform"``, ``"base"``; [] for a machine drawn by its workspace only.

    ``pose`` is a task pose of a parallel machine (default its home / workspace centre). PAR2 is drawn from its
    geometry and inverse kinematics; the 3-RPR and the hexapod from their joint coordinates.
    """
    name = getattr(mech, "name", "")
    if name == "par2":
        g = mech.geometry()
        p = np.asarray(pose if pose is not None else (0.0, 560.0), dtype=float)[:2]
        f11, f21, f12, f22 = mech.inverse(p[None])[0]
        A1, A2 = np.array([g["D1"], 0.0]), np.array([-g["D2"], 0.0])
        B1 = A1 + g["La1"] * np.array([np.cos(f11), -np.sin(f11)])
        C1 = B1 + g["Lb1"] * np.array([-np.cos(f21), -np.sin(f21)])
        B2 = A2 + g["La2"] * np.array([-np.cos(f12), -np.sin(f12)])
        C2 = B2 + g["Lb2"] * np.array([np.cos(f22), -np.sin(f22)])
        return [(np.array([A1, B1, C1]), "link"), (np.array([A2, B2, C2]), "link"), (np.array([C1, C2]), "platform"),
                (np.array([A1, A2]), "base")]
    if name == "3-rpr":
        x, y, phi = np.asarray(pose if pose is not None else mech.home_pose, dtype=float)[:3]
        R = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
        base, plat = mech._a, np.array([x, y]) + mech._b @ R.T
        segs = [(np.array([base[i], plat[i]]), "link") for i in range(len(base))]
        return segs + [(np.vstack([plat, plat[:1]]), "platform"), (np.vstack([base, base[:1]]), "base")]
    if name == "gough-stewart":
        pose = np.asarray(pose if pose is not None else mech.home_pose, dtype=float)[None]
        o, _, RQ = mech._nominal_parts(pose)
        base, plat = mech.base_joints, o[0] + RQ[0]
        segs = [(np.array([base[i], plat[i]]), "link") for i in range(len(base))]
        return segs + [(np.vstack([plat, plat[:1]]), "platform"), (np.vstack([base, base[:1]]), "base")]
    return []


def _positions(mech, ws):
    """Task positions (n, k) in mm of a workspace's poses: its points, or the forward kinematics of a joint-space
    workspace; and the coordinate names."""
    names = tuple(mech.output_groups[0].outputs)
    if getattr(mech, "task_space", False):
        cols = [list(mech.task_coordinates).index(c) for c in names]
        return np.asarray(ws.points, dtype=float)[:, cols], names
    return np.asarray(mech.forward(ws.q), dtype=float)[:, :len(names)], names


def mechanism_sketch(mech, workspace, points):
    """The nominal machine at its home pose (where the geometry allows), the workspace poses (grey: the grid or
    samples, dashed: their bounding box) and the representative points (numbered, as in points.csv), as the
    x–z (PAR2) or x–y projection; a spatial machine has a second, x–z panel."""
    W, names = _positions(mech, workspace)
    P, _ = _positions(mech, points)
    planes = [(0, 1)] if len(names) == 2 else [(0, 1), (0, 2)]
    fig, axes = _subplots(1, len(planes), figsize=(min(5.4 * len(planes), MAX_WIDTH_IN), 4.6), squeeze=False)
    try:
        segs = sketch_segments(mech, W.mean(axis=0) if mech.name == "par2" else None)
    except Exception:  # a machine whose home pose cannot be drawn: its workspace still can
        segs = []
    style = {"link": dict(color="#333333", lw=2.0, marker="o", ms=4), "platform": dict(color="#d62728", lw=2.4),
             "base": dict(color="#7f7f7f", lw=1.4, ls="--")}
    for a, (i, j) in zip(axes[0], planes):
        for pts, kind in segs:
            a.plot(pts[:, i], pts[:, j], **style[kind])
        a.plot(W[:, i], W[:, j], ".", color="#9aa6b2", ms=3, label=f"workspace ({len(W)} poses)")
        lo, hi = W.min(axis=0), W.max(axis=0)
        a.add_patch(Rectangle((lo[i], lo[j]), hi[i] - lo[i], hi[j] - lo[j], fill=False, ls="--", lw=0.9,
                              edgecolor="#1f5fa8"))
        a.plot(P[:, i], P[:, j], "D", color="#1f5fa8", ms=5, label=f"representative points ({len(P)})")
        if len(P) <= 20:
            for k in range(len(P)):
                a.annotate(str(k + 1), (P[k, i], P[k, j]), xytext=(3, 3), textcoords="offset points", fontsize=FONT)
        a.set_xlabel(f"{names[i]} [mm]")
        a.set_ylabel(f"{names[j]} [mm]" + (" (down)" if mech.name == "par2" and names[j] == "z" else ""))
        a.set_aspect("equal", adjustable="datalim")
        if mech.name == "par2" and names[j] == "z" and not a.yaxis_inverted():
            a.invert_yaxis()
        a.grid(alpha=0.3)
        a.set_title(f"{names[i]}–{names[j]} projection" + (", nominal machine at home" if segs else ""),
                    fontsize=FONT + 1)
    axes[0, 0].legend(fontsize=FONT, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    _fit(fig)
    return fig


def allocation_figure_jobs(ctx) -> dict:
    """The allocation figure, when the study has an [allocation] table."""
    f = ctx.frames
    if "allocation" not in f or "allocation_whatif" not in f:
        return {}
    al = ctx.spec.allocation or {}
    level = al.get("yield") if al.get("target") == "yield" else None
    return {"fig_allocation": lambda: allocation_bars(f["allocation"], f["allocation_whatif"], level)}
