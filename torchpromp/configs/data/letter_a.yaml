# Simulated scenario torchpromp.sim.letter_a (see the README's scenario table).
_target_: torchpromp.sim.letter_a
seed: ${seed}
