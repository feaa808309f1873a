"""The screened k-means starts of EM (``core.em.initialize``, ``SCREENED_STARTS``): with
fewer demos than dimensions the restarts are the best distinct partitions, by the lower
bound after their M-step, of ``n_init * screen`` k-means runs; with more demos every run
is a restart, as before."""

from __future__ import annotations

import numpy as np
import torch

from torchpromp.core.em import SCREENED_STARTS, fit_from, initialize, run_em


def clusters(M, d, K, sep, seed):
    rng = np.random.default_rng(seed)
    centers = rng.normal(size=(K, d)) * sep
    return torch.tensor(centers[np.arange(M) % K] + rng.normal(size=(M, d)))


def canonical(r):
    lab, seen = r.argmax(-1).tolist(), {}
    return tuple(seen.setdefault(k, len(seen)) for k in lab)


def test_the_restarts_are_the_best_distinct_partitions_of_the_runs():
    X = clusters(12, 40, 3, 0.6, 1)                          # M < d: screened
    reg = torch.full((40,), 0.5, dtype=X.dtype)
    n_init, screen = 3, 6
    got = initialize(X, None, 3, reg, torch.Generator().manual_seed(7), n_init, screen=screen)
    # the same k-means runs unscreened (the generator draws them in the same order)
    runs = initialize(X, None, 3, reg, torch.Generator().manual_seed(7), n_init * screen,
                      screen=1)
    lb = run_em(X[None].expand(n_init * screen, -1, -1), runs.weights, runs.means,
                runs.dense_covariances, torch.ones(n_init * screen, 12, dtype=X.dtype),
                reg.expand(n_init * screen, -1), 1, 0.0, resp=runs.resp,
                in_span=False).lower_bound
    want, keys = [], set()
    for i in sorted(range(n_init * screen), key=lambda i: (-float(lb[i]), i)):
        key = canonical(runs.resp[i])
        if key not in keys:
            keys.add(key)
            want.append(key)
    want = (want + want * n_init)[:n_init]           # fewer distinct ones are repeated
    assert [canonical(r) for r in got.resp] == want
    # the kept restart is at least as good as EM from any of the first n_init runs alone
    best = fit_from(got, X, None, reg, max_iter=50, tol=1e-9)
    plain = fit_from(initialize(X, None, 3, reg, torch.Generator().manual_seed(7), n_init,
                                screen=1), X, None, reg, max_iter=50, tol=1e-9)
    assert float(best.lower_bound[0]) >= float(plain.lower_bound[0]) - 1e-9


def test_with_more_demos_than_dimensions_every_run_is_a_restart():
    X = clusters(60, 4, 3, 2.0, 2)                           # M >= d: EM moves, unscreened
    reg = torch.full((4,), 1e-3, dtype=X.dtype)
    a = initialize(X, None, 3, reg, torch.Generator().manual_seed(3), 4)
    b = initialize(X, None, 3, reg, torch.Generator().manual_seed(3), 4, screen=1)
    assert torch.equal(a.resp, b.resp)
    assert SCREENED_STARTS > 1
