"""Baselines the paper compares against: a nearest-neighbour lookup table (Sect. 4.4) and
Interaction DMPs (Sect. 3.4)."""

from .dmp import DMPPosterior, InteractionDMP
from .nearest_neighbor import NearestNeighbor

__all__ = ["DMPPosterior", "InteractionDMP", "NearestNeighbor"]
