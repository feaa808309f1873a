"""The math, as pure functions on tensors: one equation per home.

Modules (one line each; ``eq.`` numbers are the paper's):

- ``analytic_shrinkage``: Ledoit-Wolf / OAS shrinkage of weighted sample covariances
  toward a per-DoF diagonal target.
- ``basis``: normalized Gaussian radial basis functions over the phase and their
  derivative (eq. 1-3).
- ``cache_keys``: when a cached tensor derived from another is still valid (version
  counters; inference-mode tensors are never reused).
- ``compression``: long observation sequences compressed to their sufficient statistics
  (eq. 5, 9, 18).
- ``conditioning``: conditioning of Gaussian weight distributions on partial observations
  (eq. 5, 16-19).
- ``em``: the one EM driver: initial parameters -> iterations -> best restart (eq. 11-15).
- ``em_result``: the result of an EM fit and what is done to it after the iterations.
- ``exceptions``: the library's own errors and warnings (scikit-learn style).
- ``factor``: low-rank-plus-diagonal M-step covariances (mixtures of probabilistic PCA
  and of factor analysers).
- ``interpolation``: linear interpolation of sampled trajectories at other abscissae.
- ``kmeans``: k-means with greedy k-means++ seeding, the initialization of EM.
- ``linalg``: Cholesky helpers: jittered factorization, solves, Gaussian log-densities.
- ``mixture``: E- and M-steps of a Gaussian mixture over weight vectors, batched
  (eq. 11-15).
- ``memory``: the machine's physical memory; a tensor larger than it is refused before
  it is allocated.
- ``noise_grid``: conditioning at a whole grid of observation-noise scales from one
  eigendecomposition.
- ``observation_rows``: the rows of the observation matrix ``H`` and the products with
  them (eq. 9).
- ``observation_inputs``: observed values and phases as checked tensors (errors name the
  argument).
- ``observations``: the observation model: which weights an observation sees, its value,
  its noise (eq. 9).
- ``online_kernels``: compiled kernels of the streaming update of the
  :class:`~torchpromp.OnlineConditioner` (eq. 5, 16, 18).
- ``phase``: phase (speed) estimation: the speed factor and time offset of an observed
  movement (eq. 18 on a grid).
- ``phase_grid``: the candidate grids of phase estimation and the phase of an observation
  under a candidate ``clip((t - t0) / (alpha T_mean), 0, 1)``.
- ``phase_prior``: the speed prior of phase estimation and recognition with the timing
  marginalized.
- ``posterior_update``: the posterior of the conditioned Gaussians from their factors
  (eq. 5, 19).
- ``projection``: per-demo ProMP weights by ridge regression on the basis (eq. 8).
- ``regularization``: regularizers scaled to the data: ``reg_covar`` and the observation
  noise per DoF.
- ``rows_factor``: where the compiled factorization of the row-table path runs, and its
  torch wrapper.
- ``rows_kernel``: compiled factorization of many small innovation matrices gathered
  from a row table (eq. 5, 18).
- ``span``: EM iterations in the span of the demos, for fewer demos than weight
  dimensions.
- ``threads``: intra-op threads chosen by problem size in the hot paths.
- ``trajectory``: trajectory marginals of weight Gaussians and their mixture moments
  (eq. 10, 19).
"""
