# @package _global_
# E10 -- beyond Sect. 5.1, Fig. 17: E5's speed changes with phase (speed) estimation
# python evaluate.py experiment=e10_phase   (quick=true for a seconds-long version)
task_name: e10_phase
experiment_name: E10
experiment_params: {}
