# python train.py [group=option ...] [key=value ...]
defaults:
  - _self_
  - data: toolbox
  - model: mixture
  - trainer: default
  - logger: tensorboard
  - paths: default
  - hydra: default
  - experiment: null

task_name: train
seed: 0
# fraction of demos held out (seeded) for the validation metric returned to sweeps
val_fraction: 0.2
# fraction of the human's trajectory observed when predicting the robot on validation demos
val_observed_fraction: 1.0
ckpt_name: model.pt
