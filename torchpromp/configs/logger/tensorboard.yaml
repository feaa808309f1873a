_target_: lightning_fabric.loggers.TensorBoardLogger
root_dir: ${paths.output_dir}/tensorboard
name: ""
version: ""
