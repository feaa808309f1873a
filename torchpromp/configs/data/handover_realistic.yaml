# Realistic scenario torchpromp.sim.handover_realistic (5-10 demos per task, timing variation, sensor
# noise, dropped samples; see the README's "Realistic scenarios"). train.py holds out
# val_fraction of these demos; data.split=test gives other demos of the same tasks.
_target_: torchpromp.sim.handover_realistic
seed: ${seed}
split: train
