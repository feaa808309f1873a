# The bundled toolbox data set (Sect. 4.3): 48 unlabeled human-robot demos, 3 tasks.
_target_: torchpromp.pipeline.training.load_demonstrations
path: ${paths.data_dir}/toolbox.npz
