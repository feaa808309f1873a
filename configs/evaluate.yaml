# python evaluate.py ckpt_path=PATH        (evaluate a checkpoint on a data set)
# python evaluate.py experiment=all        (the paper's experiments E1-E5 -> reports/)
defaults:
  - _self_
  - data: toolbox
  - eval: default
  - paths: default
  - hydra: default
  - experiment: null

task_name: evaluate
seed: 0
ckpt_path: null
