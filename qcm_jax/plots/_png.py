"""A figure to a PNG file in one draw (not public; :func:`qcm_jax.files.save_figure` calls it).

``Figure.savefig`` draws a figure with a layout engine twice: once with drawing disabled, to run
the layout, then again, with the layout switched off, to render. Drawing once with the Agg
canvas runs the layout engine at the start of that draw, then renders: the same layout, the
same pixels, one pass over the artists fewer. Two more costs go:

- Agg renderers each make their own mathtext parser, whose parse cache is per instance, so
  every figure parsed its log-axis labels (``10⁻⁵`` as mathtext) again; one parser per thread
  serves all figures drawn in that thread. A parse depends only on the string, dpi, font
  properties and antialiasing (its cache key); it holds the thread's FreeType fonts, which
  matplotlib keeps per thread, hence one parser per thread rather than one for all.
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
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image, PngImagePlugin

__all__ = ["write_png"]

COMPRESS_LEVEL = 1
# Per thread: a parse holds the thread's FreeType fonts, which are not safe to share.
_local = threading.local()


def write_png(fig: Figure, file: BinaryIO, dpi: float) -> None:
    """Draw ``fig`` once at ``dpi`` and write it to the open binary ``file`` as PNG.

    The figure's dpi and its own canvas are put back afterwards, as ``savefig`` does.
    """
    original, figure_dpi = fig.canvas, fig.dpi
    canvas = FigureCanvasAgg(fig)
    try:
        fig.dpi = dpi
        renderer = canvas.get_renderer()
        if getattr(_local, "mathtext", None) is None:
            _local.mathtext = renderer.mathtext_parser
        renderer.mathtext_parser = _local.mathtext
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
