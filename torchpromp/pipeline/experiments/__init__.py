"""The paper's experiments, one module each, and the runner that writes ``reports/``."""

from .runner import EXPERIMENTS, run_all, run_experiment

__all__ = ["EXPERIMENTS", "run_all", "run_experiment"]
