# Realistic scenario torchpromp.sim.two_agent (5-10 demos per task, timing variation, sensor
# noise, dropped samples; see the README's "Realistic scenarios"). train.py holds out
# val_fraction of these demos; data.split=test gives other demos of the same tasks.
_target_: torchpromp.sim.two_agent
seed: ${seed}
split: train
