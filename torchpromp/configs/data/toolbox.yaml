# The bundled toolbox data set (Sect. 4.3): 48 unlabeled human-robot demos, 3 tasks.
# Loaded by name from the package (torchpromp/data/toolbox.npz), from any directory.
_target_: torchpromp.data.Demonstrations.load
path: toolbox
