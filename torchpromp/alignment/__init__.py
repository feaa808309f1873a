"""Time alignment of demonstrations: the Appendix's smooth warp and DTW.

:mod:`.smooth` (the paper's smooth warp), :mod:`.dtw` (dynamic time warping),
:mod:`.warp` (interpolation at warps, shared checks), :mod:`.align` (the dispatcher).
"""

from .align import align
from .dtw import dtw_path, dtw_warps
from .smooth import smooth_warps
from .warp import warp_trajectory

__all__ = ["align", "dtw_path", "dtw_warps", "smooth_warps", "warp_trajectory"]
