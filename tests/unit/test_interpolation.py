"""The one linear interpolation (`torchpromp.core.interpolation`) against numpy.interp."""

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchpromp.core.interpolation import interpolate


@settings(max_examples=60, deadline=None, derandomize=True)
@given(T=st.integers(2, 30), C=st.integers(1, 4), n=st.integers(1, 40),
       seed=st.integers(0, 2**31 - 1))
def test_equals_numpy_interp(T, C, n, seed):
    rng = np.random.default_rng(seed)
    x = np.sort(rng.uniform(0, 1, T))
    x[1:] = np.maximum(x[1:], x[:-1] + 1e-6)             # strictly increasing
    y = rng.normal(size=(T, C))
    xq = rng.uniform(-0.2, 1.2, n)                        # also outside: held at the ends
    got = interpolate(torch.tensor(x), torch.tensor(y), torch.tensor(xq)).numpy()
    want = np.stack([np.interp(xq, x, y[:, c]) for c in range(C)], -1)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    got1 = interpolate(torch.tensor(x), torch.tensor(y[:, 0]), torch.tensor(xq)).numpy()
    np.testing.assert_allclose(got1, want[:, 0], rtol=1e-12, atol=1e-12)


def test_one_sample_is_held_and_nan_marks_its_neighbours():
    one = interpolate(torch.tensor([0.3]), torch.tensor([[2.0, 3.0]]), torch.tensor([0.0, 1.0]))
    assert one.tolist() == [[2.0, 3.0], [2.0, 3.0]]
    x = torch.tensor([0.0, 0.5, 1.0])
    y = torch.tensor([0.0, float("nan"), 1.0])
    out = interpolate(x, y, torch.tensor([0.0, 0.25, 0.75]))
    assert torch.isnan(out[1:]).all()                     # next to the missing sample
    assert interpolate(x, torch.tensor([0.0, 2.0, 1.0]), torch.tensor([0.25])).item() == 1.0


def test_repeated_abscissae_give_finite_values():
    x = torch.tensor([0.0, 0.5, 0.5, 1.0])
    y = torch.tensor([0.0, 1.0, 3.0, 4.0])
    out = interpolate(x, y, torch.tensor([0.5, 0.75]))
    assert torch.isfinite(out).all()
    assert out[1].item() == 3.5
