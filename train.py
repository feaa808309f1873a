"""Train a mixture of Interaction ProMPs from a Hydra config (same as ``torchpromp-train``).

    python train.py                                   # bundled toolbox data, 3 components
    python train.py model.n_components=5 trainer.devices=2
    python train.py -m model.n_components=1,2,3,4,5,6 # sweep; ends with a table of the runs

The configs are packaged in ``torchpromp/configs`` (``configs/`` links there), so this runs
from any directory; see :mod:`torchpromp.pipeline.cli`.
"""

from torchpromp.pipeline.cli import train

if __name__ == "__main__":
    train()
