# @package _global_
# E4 -- Sect. 4.5, Fig. 15-16: pole, LOOCV RMS vs number of components
# python evaluate.py experiment=e4_pole   (quick=true for a seconds-long version)
task_name: e4_pole
experiment_name: E4
experiment_params: {}
