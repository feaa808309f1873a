# @package _global_
# E6 -- Sect. 3.4, Fig. 4-5: Interaction ProMP vs Interaction DMP, sparse and noisy observations
# python evaluate.py experiment=e6_sparse   (quick=true for a seconds-long version)
task_name: e6_sparse
experiment_name: E6
experiment_params: {}
