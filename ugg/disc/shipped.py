"""Where the discriminator shipped with the package lives (``--disc default``, ``guide=disc``): a plain path,
so that naming it imports no torch."""

from __future__ import annotations

from pathlib import Path

SHIPPED_DISCRIMINATOR = Path(__file__).resolve().parents[1] / "checkpoints" / "disc-default"
