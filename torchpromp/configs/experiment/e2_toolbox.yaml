# @package _global_
# E2 -- Sect. 4.3, Fig. 10-11: toolbox LOOCV RMS vs number of components, recognition
# python evaluate.py experiment=e2_toolbox   (quick=true for a seconds-long version)
task_name: e2_toolbox
experiment_name: E2
experiment_params: {}
