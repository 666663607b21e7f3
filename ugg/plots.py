"""Figures for reports and checkpoints, set up in one place: matplotlib's object API on its Agg canvas
(no pyplot, so no global backend or figure registry), PNGs without a timestamp so that equal inputs
give equal bytes."""

from __future__ import annotations

import io


def figure(width: float, height: float, dpi: int = 100):
    """A new matplotlib ``Figure`` of ``width`` × ``height`` inches."""
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), dpi=dpi)


def png_bytes(drawn) -> bytes:
    """A figure as PNG bytes, without the ``Software`` stamp (the bytes depend only on what is drawn)."""
    buffer = io.BytesIO()
    drawn.savefig(buffer, format="png", metadata={"Software": None})
    return buffer.getvalue()
