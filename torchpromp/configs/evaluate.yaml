# python evaluate.py ckpt_path=PATH        (evaluate a checkpoint; or: torchpromp-evaluate ...)
# python evaluate.py experiment=all        (the paper's experiments E1-E10 -> outputs/;
#                                           reports=true regenerates reports/)
# Types and ranges: torchpromp/pipeline/config_schema.py (checked before anything runs).
defaults:
  - _self_
  - data: null          # null: the data the checkpoint was trained on (its model.run.json)
  - eval: default
  - paths: default
  - hydra: default
  - experiment: null

task_name: evaluate
seed: 0
ckpt_path: null
# tqdm progress bars; progress=false turns them off
progress: true
# experiments: quick=true is a seconds-long version (written under outputs/ only)
quick: false
# experiment=all writes into paths.reports_dir (the committed reports/) only with reports=true
reports: false

hydra:
  job:
    name: evaluate
