# @package _global_
# E1-E5 in one run: paper.md, paper.json and the figures, in the run folder under outputs/;
# python evaluate.py experiment=all reports=true (or make reports) regenerates reports/.
task_name: paper
experiment_name: all
experiment_params: {}
