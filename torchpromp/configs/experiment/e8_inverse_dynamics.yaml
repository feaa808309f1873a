# @package _global_
# E8 -- Sect. 5.3, Fig. 20: Interaction ProMP as a local inverse dynamics (planar arm)
# python evaluate.py experiment=e8_inverse_dynamics   (quick=true for a seconds-long version)
task_name: e8_inverse_dynamics
experiment_name: E8
experiment_params: {}
