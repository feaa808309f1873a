# The single Interaction ProMP of Sect. 3.2 (one Gaussian).
defaults:
  - mixture
  - _self_
n_components: 1
n_init: 1
