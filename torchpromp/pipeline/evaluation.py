"""Evaluation of fitted models: the public names of the evaluation modules in one place
(the flat-layout name ``torchpromp.evaluation`` maps here).

* :mod:`~torchpromp.pipeline.metrics`: :func:`rms`, :func:`joint_rms`,
  :func:`cartesian_metrics` (eq. 23);
* :mod:`~torchpromp.pipeline.prediction`: :func:`observation_indices`,
  :func:`predict_inferred` (batched conditioning, eq. 5, 16, 19), :class:`InferredPrediction`;
* :mod:`~torchpromp.pipeline.crossval`: :func:`fit_subsets` (B subset fits in one batched
  EM), :class:`SubsetFits`, :func:`component_labels`, :func:`loocv` (Fig. 11, 16);
* :mod:`~torchpromp.pipeline.report`: :func:`evaluate_model` (``results.json``/``.md``);
* :mod:`~torchpromp.pipeline.resources`: :func:`num_threads`, :data:`MAX_BYTES`.
"""

from __future__ import annotations

from torchpromp.pipeline.crossval import SubsetFits, component_labels, fit_subsets, loocv
from torchpromp.pipeline.metrics import cartesian_metrics, joint_rms, mean_std, rms
from torchpromp.pipeline.prediction import (
    InferredPrediction,
    observation_indices,
    predict_inferred,
)
from torchpromp.pipeline.report import evaluate_model, results_markdown
from torchpromp.pipeline.resources import MAX_BYTES, num_threads

__all__ = [
    "MAX_BYTES",
    "InferredPrediction",
    "SubsetFits",
    "cartesian_metrics",
    "component_labels",
    "evaluate_model",
    "fit_subsets",
    "joint_rms",
    "loocv",
    "mean_std",
    "num_threads",
    "observation_indices",
    "predict_inferred",
    "results_markdown",
    "rms",
]
