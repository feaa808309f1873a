# Simulated scenario torchpromp.sim.pole (see the README's scenario table).
_target_: torchpromp.sim.pole
seed: ${seed}
