# Simulated scenario torchpromp.sim.reaching (see the README's scenario table).
_target_: torchpromp.sim.reaching
seed: ${seed}
