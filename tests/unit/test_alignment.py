"""Time alignment (Appendix of the paper): smooth monotone warp vs DTW."""

import numpy as np
import pytest
import torch

from torchpromp.alignment import align, dtw_path, dtw_warps, smooth_warps, warp_trajectory
from torchpromp.data.demonstrations import Demonstrations


def signal(s):
    """A non-periodic 2-DoF sum of sines over the phase s in [0, 1]: (T,) -> (T, 2)."""
    return np.stack([np.sin(2 * np.pi * s) + 0.5 * np.sin(6 * np.pi * s + 1) + 0.3 * s,
                     np.cos(3 * np.pi * s) + 0.2 * s ** 2], axis=-1)


def inverse_warp(a, s, iters=60):
    """Solve tau + a sin(pi tau) = s for tau (monotone for |a| pi < 1) by bisection."""
    lo, hi = np.full_like(s, -0.1), np.full_like(s, 1.1)
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        big = mid + a * np.sin(np.pi * mid) > s
        hi, lo = np.where(big, mid, hi), np.where(big, lo, mid)
    return 0.5 * (lo + hi)


T_REF = 200
S = np.linspace(0.0, 1.0, T_REF)


def warped_demo(a, T):
    """A demo whose phase runs as tau + a sin(pi tau); returns (demo (T, 2), true warp (T_REF,))."""
    tau = np.linspace(0.0, 1.0, T)
    demo = signal(tau + a * np.sin(np.pi * tau))
    true = inverse_warp(a, S) * (T - 1)  # demo index showing the reference phase s
    return demo, true


@pytest.fixture(scope="module")
def five():
    ref = signal(S)
    cases = [(-0.1, 150), (-0.05, 180), (0.05, 230), (0.1, 260), (0.1, 200)]
    demos, trues = zip(*(warped_demo(a, T) for a, T in cases))
    return [ref, *demos], list(trues)


@pytest.fixture(scope="module")
def five_aligned(five):
    trajs, _ = five
    return align(trajs, reference=0, method="smooth")


def test_smooth_recovers_known_warp_batched(five, five_aligned):
    trajs, trues = five
    aligned, warps = five_aligned  # all 5 demos in one batched call
    assert len(aligned) == len(warps) == 6
    torch.testing.assert_close(warps[0], torch.arange(T_REF, dtype=torch.float64))
    for k, (y, true) in enumerate(zip(trajs[1:], trues), start=1):
        T = y.shape[0]
        assert warps[k].shape == (T_REF,) and warps[k].dtype == torch.float64
        phase_err = np.abs(warps[k].numpy() - true).max() / (T - 1)
        assert phase_err < 0.01, f"demo {k}: phase error {phase_err:.4f} of the duration"
        assert aligned[k].shape == (T_REF, 2)
        # the aligned demo matches the reference much better than the unaligned resampling
        before = np.abs(warp_trajectory(y, np.linspace(0, T - 1, T_REF)).numpy() - trajs[0]).max()
        after = np.abs(aligned[k].numpy() - trajs[0]).max()
        assert after < 0.1 * before


def test_smooth_warp_strictly_monotone_continuous_but_dtw_repeats(five, five_aligned):
    trajs, trues = five
    _, warps = five_aligned
    k = 5  # same length as the reference, as in Fig. 21
    T = trajs[k].shape[0]
    d = np.diff(warps[k].numpy())
    assert (d > 0).all(), "smooth warp must be strictly increasing (no repeated indices)"
    assert d.max() < 3.0 * (T - 1) / (T_REF - 1), "smooth warp must not jump"
    assert warps[k].min() >= 0 and warps[k].max() <= T - 1
    _, dwarps = align(trajs, reference=0, method="dtw")
    dd = np.diff(dwarps[k].numpy())
    assert (dd >= 0).all()
    assert (dd == 0).sum() >= 5, "DTW should repeat indices on this data (Fig. 21a)"
    assert np.abs(dwarps[k].numpy() - np.round(dwarps[k].numpy())).max() == 0
    # and DTW still roughly follows the true warp
    assert np.abs(dwarps[k].numpy() - trues[k - 1]).max() / (T - 1) < 0.02


def test_batched_equals_single_demo_calls(five, five_aligned):
    trajs, _ = five
    _, warps = five_aligned
    for k in (1, 4):
        single = smooth_warps([trajs[0], trajs[k]], reference=0)[1]
        torch.testing.assert_close(warps[k], single, atol=1e-8, rtol=0)


def test_time_shift_is_recovered():
    ref = signal(S)
    tau = np.linspace(0.0, 1.0, 200)
    demo = signal(np.clip(1.1 * tau - 0.1, 0.0, 1.0))  # waits 9% of its duration, then moves
    _, warps = align([ref, demo], method="smooth")
    true = (S + 0.1) / 1.1 * 199
    assert np.abs(warps[1].numpy() - true).max() / 199 < 0.01


def test_dtw_window_and_slope_constraint(five):
    trajs, trues = five
    ref, y = trajs[0], trajs[5]
    path, cost = dtw_path(ref, y, window=10)
    p = path.numpy()
    assert tuple(p[0]) == (0, 0) and tuple(p[-1]) == (T_REF - 1, y.shape[0] - 1)
    assert (np.diff(p, axis=0) >= 0).all() and (np.diff(p, axis=0).sum(1) >= 1).all()
    assert np.abs(p[:, 1] - p[:, 0] * (y.shape[0] - 1) / (T_REF - 1)).max() <= 10
    _, free_cost = dtw_path(ref, y)
    assert cost >= free_cost - 1e-9
    # a band too narrow for the true warp (up to ~9 samples off the diagonal) bites
    narrow = dtw_warps([ref, y], window=2)[1].numpy()
    assert np.abs(narrow - np.linspace(0, y.shape[0] - 1, T_REF)).max() <= 2.5 + 1e-9
    # slope constraint P=1: no more than one horizontal/vertical step in a row
    pp = dtw_path(ref, y, step_pattern="symmetricP1")[0].numpy()
    steps = np.diff(pp, axis=0)
    straight = (steps.min(axis=1) == 0)
    assert not (straight[1:] & straight[:-1]).any()
    # asymmetric: exactly one demo index per reference step
    _, w = align([ref, y], method="dtw", step_pattern="asymmetric", window=15)
    assert w[1].shape == (T_REF,)
    assert np.abs(w[1].numpy() - trues[4]).max() / (y.shape[0] - 1) < 0.03
    with pytest.raises(ValueError, match="no warping path"):  # slope 200:60 > 2 impossible
        dtw_path(ref, y[:60], step_pattern="symmetricP1")


def test_demonstrations_in_demonstrations_out(five):
    trajs, _ = five
    times = [torch.arange(y.shape[0], dtype=torch.float64) * 0.02 + 1.0 for y in trajs]
    demos = Demonstrations(trajs, times, dof_names=["a", "b"], observed=["a"],
                           labels=[0, 1, 1, 0, 0, 1], sources=[f"f{i}.csv" for i in range(6)])
    out, warps = align(demos, reference=2, method="dtw")
    assert isinstance(out, Demonstrations)
    T2 = trajs[2].shape[0]
    assert out.lengths == [T2] * 6 and all(w.shape == (T2,) for w in warps)
    for t in out.times:
        torch.testing.assert_close(t, times[2])
    assert out.dof_names == ["a", "b"] and out.observed == [0]
    assert out.labels.tolist() == [0, 1, 1, 0, 0, 1] and out.sources == demos.sources
    torch.testing.assert_close(out.trajectories[2], demos.trajectories[2])
    # cost on a subset of DoFs by name
    _, w2 = align(demos, reference=2, method="dtw", dofs=["a"])
    assert len(w2) == 6


def test_errors():
    a, b = np.zeros((20, 2)), np.zeros((30, 3))
    with pytest.raises(ValueError, match=r"demo 1 has 3 DoFs"):
        align([a, b])
    with pytest.raises(ValueError, match=r"demo 2 has 3 DoFs"):
        align([a, a, b], method="dtw")
    with pytest.raises(ValueError, match="reference index 5 out of range"):
        align([a, a], reference=5)
    with pytest.raises(ValueError, match="reference index -3"):
        align([a, a], reference=-3)
    with pytest.raises(ValueError, match="unknown method 'spline'"):
        align([a, a], method="spline")
    with pytest.raises(TypeError, match="window"):
        align([a, a], method="smooth", window=3)
    with pytest.raises(ValueError, match="step_pattern"):
        align([a, a], method="dtw", step_pattern="nope")


def test_callers_arrays_unchanged(five):
    trajs, _ = five
    np_in = [y.copy() for y in trajs[:3]]
    t_in = [torch.tensor(y, requires_grad=False) for y in trajs[:3]]
    np_before = [y.copy() for y in np_in]
    t_before = [y.clone() for y in t_in]
    for method, kw in (("smooth", {"n_iter": 50}), ("dtw", {})):
        for inputs in (np_in, t_in):
            out, _ = align(inputs, method=method, **kw)
            out[0][:] = 123.0  # outputs do not alias the inputs either
            out[1][:] = 123.0
    for y, y0 in zip(np_in, np_before):
        np.testing.assert_array_equal(y, y0)
    for y, y0 in zip(t_in, t_before):
        torch.testing.assert_close(y, y0, rtol=0, atol=0)


@pytest.mark.parametrize("D", [1, 3])
@pytest.mark.parametrize("pattern", ["symmetric1", "symmetric2", "symmetricP1", "asymmetric"])
def test_dtw_matches_dtw_python(D, pattern):
    """Differential test against Giorgino's dtw (dtw-python): same Euclidean local cost,
    same accumulated cost (its ``distance``) and the same warping path."""
    dtw = pytest.importorskip("dtw", reason="dtw-python (a dev dependency) is not installed")
    from scipy.spatial.distance import cdist

    rng = np.random.default_rng(100 * D + len(pattern))
    for n in range(3):
        x = rng.normal(size=(25 + 7 * n, D)).cumsum(0)                 # random walks
        y = rng.normal(size=(40 - 3 * n, D)).cumsum(0)
        theirs = dtw.dtw(cdist(x, y), step_pattern=getattr(dtw, pattern))
        path, cost = dtw_path(x, y, step_pattern=pattern)
        assert cost == pytest.approx(theirs.distance, rel=1e-12, abs=1e-12)
        np.testing.assert_array_equal(path.numpy(), np.stack([theirs.index1, theirs.index2], 1))
    # a Sakoe-Chiba band: for equal lengths our length-scaled band is theirs |i - j| <= w
    x, y = rng.normal(size=(30, D)).cumsum(0), rng.normal(size=(30, D)).cumsum(0)
    theirs = dtw.dtw(cdist(x, y), step_pattern=getattr(dtw, pattern),
                     window_type="sakoechiba", window_args={"window_size": 4})
    path, cost = dtw_path(x, y, window=4, step_pattern=pattern)
    assert cost == pytest.approx(theirs.distance, rel=1e-12, abs=1e-12)
    np.testing.assert_array_equal(path.numpy(), np.stack([theirs.index1, theirs.index2], 1))


@pytest.mark.parametrize("pattern", ["symmetric1", "symmetricP1", "asymmetric"])
def test_dtw_warps_batched_over_ragged_demos_equal_single_paths(five, pattern):
    """dtw_warps runs all demos in one DP sweep; each warp equals the demo's own dtw_path."""
    from torchpromp.alignment.dtw import path_to_warp
    from torchpromp.alignment.warp import dof_scale

    trajs, _ = five
    ref = torch.tensor(trajs[0])
    warps = dtw_warps(trajs, reference=0, step_pattern=pattern, window=40)
    scale = dof_scale(ref, True)
    for k in range(1, len(trajs)):
        path, _ = dtw_path(ref, trajs[k], step_pattern=pattern, window=40, scale=scale)
        torch.testing.assert_close(warps[k], path_to_warp(path, T_REF), rtol=0, atol=0)
