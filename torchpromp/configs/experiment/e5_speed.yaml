# @package _global_
# E5 -- Sect. 5.1, Fig. 17: partial observations and human speed changes
# python evaluate.py experiment=e5_speed   (quick=true for a seconds-long version)
task_name: e5_speed
experiment_name: E5
experiment_params: {}
