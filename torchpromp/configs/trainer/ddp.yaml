# Two CPU processes (gloo); EM sufficient statistics are all-reduced.
defaults:
  - default
  - _self_
devices: 2
strategy: ddp_spawn
