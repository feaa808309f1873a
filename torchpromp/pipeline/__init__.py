"""Training under Lightning Fabric, evaluation, reports and the paper's experiments.

Imports Hydra, Fabric, TensorBoard and matplotlib lazily, where they are used.
"""
