"""Time alignment of demonstrations: the Appendix's smooth warp and DTW."""

from .align import align, dtw_path, dtw_warps, smooth_warps, warp_trajectory

__all__ = ["align", "dtw_path", "dtw_warps", "smooth_warps", "warp_trajectory"]
