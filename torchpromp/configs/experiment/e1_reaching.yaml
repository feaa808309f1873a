# @package _global_
# E1 -- Sect. 4.2, Fig. 6-7: reaching, robot end-effector error at test positions
# python evaluate.py experiment=e1_reaching   (quick=true for a seconds-long version)
task_name: e1_reaching
experiment_name: E1
experiment_params: {}
