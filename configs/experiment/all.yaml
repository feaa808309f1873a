# @package _global_
# E1-E5 in one run; writes reports/paper.md, reports/paper.json and the figures.
# python evaluate.py experiment=all
task_name: paper
experiment_name: all
quick: false
experiment_params: {}
