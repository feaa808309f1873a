"""Progress bars of the pipeline: re-exported from :mod:`torchpromp.progress`.

The implementation moved to the leaf module :mod:`torchpromp.progress` so that lower layers
(:mod:`torchpromp.alignment`) can show bars without importing the pipeline; this module
keeps the old import path. The on/off switch (:func:`set_progress`) is shared.
"""

from __future__ import annotations

from ..progress import (
    DELAY_SECONDS,
    NullBar,
    process_rank,
    progress_bar,
    progress_enabled,
    progress_switch,
    set_progress,
)

__all__ = ["DELAY_SECONDS", "NullBar", "process_rank", "progress_bar", "progress_enabled",
           "progress_switch", "set_progress"]
