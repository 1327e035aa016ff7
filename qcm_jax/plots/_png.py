"""A figure to a PNG file in one draw (not public; :func:`qcm_jax.files.save_figure` calls it).

``Figure.savefig`` draws a figure with a layout engine twice: once with drawing disabled, to run
the layout, then again, with the layout switched off, to render. Drawing once with the Agg
canvas runs the layout engine at the start of that draw, then renders: the same layout, the
same pixels, one pass over the artists fewer. Two more costs go:

- A canvas makes a renderer for its figure, and text metrics and mathtext parses (log-axis
  labels such as ``10⁻⁵``) are cached per renderer, so every figure measured and parsed its
  texts anew. Here each thread keeps one renderer per pixel size and dpi, cleared before each
  draw as a canvas clears its own between redraws: figures drawn one after another reuse what
  earlier ones measured (a cached value depends only on the text, font properties and dpi).
  Per thread, because the cached parses hold that thread's FreeType fonts.
- The figure's background is opaque, so the alpha channel is 255 everywhere: the PNG is written
  as RGB (the same pixels, a quarter less data) at zlib level 1 rather than 6 (encoding 30–50 %
  faster; the files come out between 8 % smaller and 9 % larger than matplotlib's RGBA at 6).
  A figure with any transparent pixel keeps RGBA.

The PNG carries matplotlib's metadata (``Software``) and the dpi, as ``savefig`` writes them.
"""

from __future__ import annotations

import threading
from typing import BinaryIO

import matplotlib as mpl
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg, RendererAgg
from matplotlib.figure import Figure
from PIL import Image, PngImagePlugin

__all__ = ["savefig_settings_plain", "write_png"]

COMPRESS_LEVEL = 1
RENDERERS_KEPT = 4  # per thread: the figures of a run come in a few sizes
_local = threading.local()


class _Canvas(FigureCanvasAgg):
    """An Agg canvas that draws with its thread's renderer of the figure's size and dpi."""

    def get_renderer(self):
        w, h = self.get_width_height(physical=True)
        key = (w, h, self.figure.dpi)
        kept = _local.__dict__.setdefault("renderers", {})
        if key not in kept:
            if len(kept) >= RENDERERS_KEPT:
                kept.pop(next(iter(kept)))
            kept[key] = RendererAgg(w, h, self.figure.dpi)
        self.renderer = kept[key]
        return self.renderer


def savefig_settings_plain() -> bool:
    """True when matplotlib's ``savefig.*`` settings (a matplotlibrc may change them) would not
    change a saved figure: no tight bounding box, no transparency, the figure's own colours.
    Otherwise ``savefig`` must do the saving, for :func:`write_png` follows none of them."""
    rc = mpl.rcParams
    return (rc["savefig.bbox"] in (None, "standard") and not rc["savefig.transparent"]
            and rc["savefig.facecolor"] == "auto" and rc["savefig.edgecolor"] == "auto")


def write_png(fig: Figure, file: BinaryIO, dpi: float) -> None:
    """Draw ``fig`` once at ``dpi`` and write it to the open binary ``file`` as PNG.

    The figure's dpi and its own canvas are put back afterwards, as ``savefig`` does.
    """
    original, figure_dpi = fig.canvas, fig.dpi
    canvas = _Canvas(fig)
    try:
        fig.dpi = dpi
        canvas.draw()
        rgba = np.asarray(canvas.buffer_rgba())
        image = Image.fromarray(rgba[..., :3] if rgba[..., 3].min() == 255 else rgba)
        info = PngImagePlugin.PngInfo()
        info.add_text("Software", f"Matplotlib version{mpl.__version__}, https://matplotlib.org/")
        image.save(file, format="png", pnginfo=info, dpi=(dpi, dpi),
                   compress_level=COMPRESS_LEVEL)
    finally:
        fig.dpi = figure_dpi
        fig.set_canvas(original)
