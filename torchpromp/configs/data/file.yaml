# Your own recordings: an .npz written by Demonstrations.save (data.path=...).
_target_: torchpromp.pipeline.training.load_demonstrations
path: ???
