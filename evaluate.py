"""Evaluate a checkpoint, or run the paper's experiments, from a Hydra config.

    python evaluate.py ckpt_path=outputs/train/<run>/model.pt      # results.json/.md, figures
    python evaluate.py experiment=e2_toolbox                       # one paper experiment
    python evaluate.py experiment=all                              # E1-E5 -> reports/paper.md
"""

import hydra
from omegaconf import DictConfig

from torchpromp.pipeline.cli import check_overrides


@hydra.main(version_base="1.3", config_path="configs", config_name="evaluate")
def main(cfg: DictConfig):
    from torchpromp.pipeline.evaluation_runner import run_evaluation

    out = run_evaluation(cfg)
    for key, value in out["summary"].items():
        print(f"{key}: {value}")
    print(f"results written to {out['out_dir']}")
    return out["metric"]


if __name__ == "__main__":
    check_overrides("configs", "evaluate")
    main()
