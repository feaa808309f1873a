# @package _global_
# E3 -- Sect. 4.4, Fig. 13c: ProMP vs nearest-neighbour lookup vs training-set size
# python evaluate.py experiment=e3_nearest_neighbor   (quick=true for a seconds-long version)
task_name: e3_nearest_neighbor
experiment_name: E3
experiment_params: {}
