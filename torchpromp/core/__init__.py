"""The math, as pure functions on tensors: one equation per home.

``basis`` (eq. 1-3), ``projection`` (ridge weights, eq. 8), ``mixture`` (E- and M-steps,
eq. 11-15), ``em`` (the one EM driver), ``regularization`` (data-scaled regularizers),
``observations`` (the observation model of eq. 9), ``conditioning`` (eq. 5, 16-18) and
``linalg`` (Cholesky helpers).
"""
