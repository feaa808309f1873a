# Realistic scenario torchpromp.sim.weak_coupling (5-10 demos per task, timing variation, sensor
# noise, dropped samples; see the README's "Realistic scenarios"). train.py holds out
# val_fraction of these demos; data.split=test gives other demos of the same tasks.
_target_: torchpromp.sim.weak_coupling
seed: ${seed}
split: train
