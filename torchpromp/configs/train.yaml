# python train.py [group=option ...] [key=value ...]   (or: torchpromp-train ...)
# Types and ranges: torchpromp/pipeline/config_schema.py (checked before anything runs).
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
# fraction of demos held out (seeded) for the validation metric returned to sweeps; the
# split is recorded next to the checkpoint (model.run.json) and evaluate.py scores on it
val_fraction: 0.2
# fraction of the human's trajectory observed when predicting the robot on validation demos
val_observed_fraction: 1.0
# leave-one-out score of the training demos (tp.select_n_components's metric, this K):
# recorded as loocv_rms; the -m sweep's table marks the K its rule chooses. Its cost grows
# with the square of the demos (160 demos: 30 s), so it is skipped above loocv_max_demos
loocv: true
loocv_max_demos: 200
# start EM from the data's task labels (data.labels for a CSV folder) instead of k-means:
# for recordings whose many jittering DoFs outweigh the few that tell the tasks apart
use_labels: false
ckpt_name: model.pt
# tqdm progress bars (rank 0 only); progress=false turns them off
progress: true

hydra:
  job:
    name: train
  callbacks:
    sweep_summary:
      # -m: ends with a table of the sweep (swept values -> validation and LOOCV RMS, the
      # K that select_n_components would choose marked)
      _target_: torchpromp.pipeline.sweep.SweepSummary
