# @package _global_
# E9 -- Appendix, Fig. 21: the paper's smooth time alignment vs DTW on warped demos
# python evaluate.py experiment=e9_alignment   (quick=true for a seconds-long version)
task_name: e9_alignment
experiment_name: E9
experiment_params: {}
