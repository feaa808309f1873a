"""The streaming phase estimator under an audit of its pruning, its threads and its inputs
(2026-12-25): every component keeps its best timings (a task switch is followed), pruning is
off where the temperature does not apply, readers never see an update half done, a value too large is refused whether or
not the timing reads it, and the arguments are checked with errors that name them."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.model.online_phase import PhaseEstimatingOnlineConditioner

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def stream():
    demos = tp.sim.toolbox(0)
    model = tp.InteractionProMP(n_components=3, n_basis=10, random_state=0).fit(demos[::2])
    test = tp.sim.toolbox(1)
    return model, test.times[0], test.trajectories[0][:, list(test.observed)]


def test_dropped_components_have_no_timing_of_their_own(stream):
    """An audit: under pruning, component_alpha / component_t0 of the less probable
    components read the grid's first point. A component whose own timings were dropped
    reads NaN now; the recognized one's equal the batch estimator's."""
    model, t, y = stream
    grid = {"speed_factors": np.geomspace(0.5, 2, 15), "offsets": np.linspace(-0.5, 0.5, 11)}
    on = PhaseEstimatingOnlineConditioner(model, **grid)
    for tk, yk in zip(t, y):
        on.update(float(tk), yk)
    est = on.phase_estimate
    batch = tp.estimate_phase(model, t, y, refine=False, **grid)
    C = est.component
    assert C == batch.component and on.n_active < 15 * 11 * 3
    assert est.component_alpha[C] == batch.component_alpha[C]
    assert est.component_t0[C] == batch.component_t0[C]
    lost = torch.isnan(est.component_alpha)
    assert bool(lost.any()) and not bool(lost[C])
    assert torch.equal(lost, torch.isnan(est.component_t0))
    exact = PhaseEstimatingOnlineConditioner(model, prune_margin=None, **grid)
    for tk, yk in zip(t, y):
        exact.update(float(tk), yk)
    assert not bool(torch.isnan(exact.phase_estimate.component_alpha).any())


def test_a_task_switch_is_followed(stream):
    """An audit: the first 20 % of one task's demo followed by the rest of another's. The
    pruning had dropped every timing of the second task and stayed on the first (p = 1);
    each component keeps its best timings now, and the pruned stream recognizes what the
    batch estimator does."""
    model, _, _ = stream
    test = tp.sim.toolbox(1)
    lab = test.labels.tolist()
    ia, ib = lab.index(1), [i for i, v in enumerate(lab) if v == 2][1]
    obs = list(test.observed)
    ta, ya = test.times[ia], test.trajectories[ia][:, obs]
    tb, yb = test.times[ib], test.trajectories[ib][:, obs]
    na, nb = int(0.2 * len(ta)), int(0.2 * len(tb))
    t = torch.cat([ta[:na], tb[nb:] - tb[nb] + ta[na - 1] + 0.02])
    y = torch.cat([ya[:na], yb[nb:]])
    on = PhaseEstimatingOnlineConditioner(model)
    for tk, yk in zip(t, y):
        on.update(float(tk), yk)
    batch = tp.estimate_phase(model, t, y, refine=False, speed_factors=on.speed_factors,
                              offsets=on.offsets)
    assert on.n_active < on.speed_factors.numel() * on.n_offsets * 3
    torch.testing.assert_close(on.probs, batch.component_probs, rtol=0, atol=1e-6)
    assert on.component == batch.component
    # the timing is that of the kept candidates: near the batch estimator's, not equal
    assert abs(on.phase_estimate.alpha / batch.alpha - 1) < 0.1


def test_pruning_is_off_where_the_temperature_does_not_apply(stream):
    """The margin reads the timing temperature, calibrated at the default density of reads
    and the model's noise: with every sample read or a noise of one's own, "auto" keeps
    every candidate (an audit: a 3000-sample stream read whole, and noise 1e-8, ended on
    one stale candidate); an explicit margin still applies."""
    model = stream[0]
    assert PhaseEstimatingOnlineConditioner(model).prune_margin == 30.0
    assert PhaseEstimatingOnlineConditioner(model, timing_spacing=None).prune_margin is None
    assert PhaseEstimatingOnlineConditioner(model, noise=1e-8).prune_margin is None
    assert PhaseEstimatingOnlineConditioner(model, noise=1e-8,
                                            prune_margin=12).prune_margin == 12.0


def test_readers_never_see_an_update_half_done(stream):
    """update() in a worker thread (the README's advice for a slow grid) while the main
    thread reads the prediction: no reader error, and every read is a state of the stream."""
    model, t, y = stream
    on = PhaseEstimatingOnlineConditioner(model, speed_factors=np.geomspace(0.5, 2, 9),
                                          n_offsets=9)
    on.update(float(t[0]), y[0])
    errors, done = [], threading.Event()

    def worker():
        try:
            for tk, yk in zip(t[1:], y[1:]):
                on.update(float(tk), yk)
        finally:
            done.set()

    th = threading.Thread(target=worker)
    th.start()
    reads = 0
    while not done.is_set():
        try:
            band = on.trajectory_at([float(t[0])])
            assert band.mean.shape == (1, len(on.out_dofs))
            reads += 1
        except Exception as err:  # noqa: BLE001 -- any error is the failure
            errors.append(repr(err))
    th.join()
    assert not errors and reads > 0
    assert on.n_observations == len(t)


def test_a_value_too_large_is_refused_read_or_not(stream):
    """A value whose square overflows was refused when the timing read it and silently kept
    (breaking every later read) when its time bin had been read already."""
    model, t, y = stream
    on = PhaseEstimatingOnlineConditioner(model)
    on.update(float(t[0]), y[0])
    before = on.grid_log_likelihood.clone(), on.n_observations
    with pytest.raises(ValueError, match="too large"):
        on.update(float(t[0]) + 1e-4, torch.full((y.shape[1],), 1e300, dtype=torch.float64))
    assert on.n_observations == before[1]
    assert torch.equal(on.grid_log_likelihood, before[0])
    on.mean()                                          # still readable


@pytest.mark.parametrize(("margin", "error", "words"), [
    (10 ** 400, ValueError, "positive, finite"), (0, ValueError, "positive"),
    (math.nan, ValueError, "positive"), (True, TypeError, "a number of nats"),
    ("30", TypeError, "a number of nats"), ([30], TypeError, "a number of nats")])
def test_prune_margin_is_checked(stream, margin, error, words):
    with pytest.raises(error, match=words):
        PhaseEstimatingOnlineConditioner(stream[0], prune_margin=margin)


def test_prune_margin_takes_numpy_and_torch_scalars(stream):
    for m in (np.array(20.0), np.float32(20.0), torch.tensor(20.0), 20):
        assert PhaseEstimatingOnlineConditioner(stream[0], prune_margin=m).prune_margin == 20.0


@pytest.mark.parametrize("times", [[True], "0.3", ["a"]])
def test_trajectory_at_wants_numbers(stream, times):
    model, t, y = stream
    on = PhaseEstimatingOnlineConditioner(model, speed_factors=[1.0], n_offsets=3)
    on.update(float(t[0]), y[0])
    with pytest.raises(TypeError, match="trajectory_at: times must be numbers"):
        on.trajectory_at(times)
