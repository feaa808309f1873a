# @package _global_
# E7 -- Sect. 5.2, Fig. 18-19: via-points and PI^2 trajectory optimization (letter a)
# python evaluate.py experiment=e7_pi2   (quick=true for a seconds-long version)
task_name: e7_pi2
experiment_name: E7
experiment_params: {}
