# Simulated scenario torchpromp.sim.handover (see the README's scenario table).
_target_: torchpromp.sim.handover
seed: ${seed}
