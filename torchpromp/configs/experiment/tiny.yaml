# @package _global_
# A seconds-long run for tests and smoke checks.
defaults:
  - override /data: toolbox
task_name: tiny
model:
  n_components: 3
  n_basis: 8
  n_init: 1
  max_iter: 20
trainer:
  progress: false
