# Mixture of Interaction ProMPs (Sect. 3.3). reg_covar / obs_noise are fractions of each
# DoF's variance (scaling: dof); see the README "Defaults" section.
_target_: torchpromp.InteractionProMP
n_components: 3
n_basis: 20
reg_covar: 1.0e-2
obs_noise: 1.0e-3
scaling: dof
n_init: 5
max_iter: 100
tol: 1.0e-6
random_state: ${seed}
