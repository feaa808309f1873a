# Simulated scenario torchpromp.sim.planar_arm (see the README's scenario table).
_target_: torchpromp.sim.planar_arm
seed: ${seed}
