"""Evaluate a checkpoint, or run the paper's experiments, from a Hydra config (same as
``torchpromp-evaluate``).

    python evaluate.py ckpt_path=outputs/train/<run>/model.pt      # on its held-out demos
    python evaluate.py ckpt_path=... eval.split=all data=pole       # other demos
    python evaluate.py experiment=e2_toolbox                       # one paper experiment
    python evaluate.py experiment=all reports=true                 # E1-E5 -> reports/paper.md

See :mod:`torchpromp.pipeline.cli`.
"""

from torchpromp.pipeline.cli import evaluate

if __name__ == "__main__":
    evaluate()
