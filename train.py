"""Train a mixture of Interaction ProMPs from a Hydra config.

    python train.py                                   # bundled toolbox data, 3 components
    python train.py model.n_components=5 trainer.devices=2
    python train.py -m model.n_components=1,2,3,4,5,6 # sweep; returns the validation RMS
"""

import hydra
from omegaconf import DictConfig

from torchpromp.pipeline.cli import check_overrides


@hydra.main(version_base="1.3", config_path="configs", config_name="train")
def main(cfg: DictConfig) -> float | None:
    from torchpromp.pipeline.training import run_training

    out = run_training(cfg)
    print(f"checkpoint: {out['ckpt_path']}")
    if out["log_dir"]:
        print(f"tensorboard logs: {out['log_dir']}  (tensorboard --logdir {out['log_dir']})")
    print(f"lower bound {out['lower_bound']:.6g} after {out['n_iter']} EM iterations"
          f" (converged: {out['converged']})")
    if out["val_rms"] is not None:
        print(f"validation RMS of the inferred DoFs: {out['val_rms']:.6g}")
    return out["val_rms"]


if __name__ == "__main__":
    check_overrides("configs", "train")
    main()
