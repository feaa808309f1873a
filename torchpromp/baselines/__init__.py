"""Baselines the paper compares against (Sect. 4.4): a nearest-neighbour lookup table."""

from .nearest_neighbor import NearestNeighbor

__all__ = ["NearestNeighbor"]
