defaults:
  - default
  - _self_
accelerator: cuda
devices: 1
