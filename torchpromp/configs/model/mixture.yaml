# Mixture of Interaction ProMPs (Sect. 3.3), with the library's defaults: reg_covar,
# obs_noise and the cross-DoF coupling shrinkage "auto" (chosen per fit by held-out
# predictive likelihood); numbers are fractions of each DoF's variance (scaling: dof).
# See the README "Defaults" section.
_target_: torchpromp.InteractionProMP
n_components: 3
n_basis: 20
reg_covar: auto
obs_noise: auto
coupling_shrinkage: auto
covariance_type: full
n_factors: null              # rank of "ppca" / "factor" (an integer or auto)
scaling: dof
timing_temperature: auto     # likelihood temperature of phase estimation (README)
n_init: 5
max_iter: 100
tol: 1.0e-6
random_state: ${seed}
