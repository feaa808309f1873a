"""Streaming phase estimation: one update of ``tp.PhaseEstimatingOnlineConditioner``
against re-running the batch ``tp.estimate_phase`` on every observation so far.

Run: ``make bench`` or ``.venv/bin/python bench/bench_online_phase.py [--quick]``.
Models fitted with the defaults (only ``n_components`` and ``n_basis=20`` given) on
``tp.sim.toolbox`` (3 observed DoFs, K = 3) and ``tp.sim.two_agent`` (12 observed DoFs,
K = 4; also estimated from 3 of them, ``dofs=``), one test demo streamed sample by sample
at its recording rate, on the conditioner's default grid (15 speeds x 17 offsets, "live"),
on the batch estimator's (29 x 51, "full") and on the coarse one (9 x 9). The batch column is what a user without the
online form would pay per new sample: ``estimate_phase(..., refine=False)`` (the same grid
scores, equal recognition) on all the observations so far, at the last update measured.
One intra-op thread (a controller thread); medians over the updates after the first.
Every sample is read here (``timing_spacing=None``: the cost of one update); by default the
timing reads at most one sample per ``min(speed_factors) * duration_ / 28`` seconds
(``core/phase_thinning``) and the others cost nothing: the last column is the share of this
stream's samples that the default reads. A second table times the batch estimator on the
first half of the demo in information form (``core/information_form``, the default where it
applies) and in the innovation form it replaced. A third streams whole demos after a rest,
as live, with and without the default pruning of negligible candidates
(``core/candidate_pruning``): total compute against the stream's duration.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
import warnings

import numpy as np
import torch

import torchpromp as tp

COARSE = {"speed_factors": np.geomspace(0.5, 2, 9), "n_offsets": 9}
#: the conditioner's default (``core.phase_grid.LIVE_GRID``) and the batch estimator's grid
LIVE = {"speed_factors": np.geomspace(0.5, 2, 15), "n_offsets": 17}
FULL = {"speed_factors": np.geomspace(0.5, 2, 29), "n_offsets": 51}


def case(name: str):
    """``(model, times (n,), values (n, P), dofs)`` of one streamed demo."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if name == "toolbox":
            demos = tp.sim.toolbox(0)
            model = tp.InteractionProMP(n_components=3, n_basis=20).fit(demos)
            test = tp.sim.toolbox(1)
        else:
            demos = tp.sim.two_agent(0, split="train")
            model = tp.InteractionProMP(n_components=4, n_basis=20).fit(demos)
            test = tp.sim.two_agent(0, split="test")
    obs = list(test.observed)
    dofs = obs[:3] if name == "two_agent, 3 DoFs" else obs
    return model, test.times[0], test.trajectories[0][:, dofs], dofs


def measure(model, times, values, dofs, grid: dict, n: int) -> dict:
    """Median online update [s], the first one, the state [MB] and one batch estimate
    on the same observations [s]."""
    on = tp.PhaseEstimatingOnlineConditioner(model, dofs=dofs, timing_spacing=None,
                                             prune_margin=None, **grid)
    thin = tp.PhaseEstimatingOnlineConditioner(model, dofs=dofs, prune_margin=None, **grid)
    steps = []
    for j in range(n):
        t0 = time.perf_counter()
        on.update(float(times[j]), values[j])
        steps.append(time.perf_counter() - t0)
    A, O = on.speed_factors.shape[0], on.n_offsets
    PN = len(dofs) * model.n_basis
    state = A * O * model.n_components * PN * PN * 8 / 2 ** 20
    t0 = time.perf_counter()
    est = tp.estimate_phase(model, times[:n], values[:n], dofs=dofs, refine=False,
                            timing_spacing=None, **grid)
    batch = time.perf_counter() - t0
    for j in range(n):
        thin.update(float(times[j]), values[j])
    same = bool(torch.allclose(est.component_probs, on.probs, rtol=1e-6, atol=1e-9))
    return {"first": steps[0], "update": statistics.median(steps[1:]), "state": state,
            "batch": batch, "candidates": A * O, "same": same,
            "read": thin.n_timing_observations / n}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer updates, no 12-DoF default")
    a = ap.parse_args()
    torch.set_num_threads(1)
    n = 8 if a.quick else 16
    print(f"torch {torch.__version__}; 1 intra-op thread; {n} updates per row\n")
    print("| data | observed DoFs | grid (candidates) | state [MB] | first update [s] | "
          "update [s] | batch estimate [s] | ratio (batch / update) | same recognition | "
          "read by default |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in ("toolbox", "two_agent, 3 DoFs", "two_agent"):
        model, times, values, dofs = case(name)
        for gname, grid in (("live", LIVE), ("full", FULL), ("coarse", COARSE)):
            if a.quick and name == "two_agent" and gname == "full":
                continue
            r = measure(model, times, values, dofs, grid, n)
            print(f"| {name.split(',')[0]} | {len(dofs)} | {gname} ({r['candidates']}) | "
                  f"{r['state']:.0f} | {r['first']:.3f} | {r['update']:.4f} | "
                  f"{r['batch']:.3f} | {r['batch'] / r['update']:.1f} | {r['same']} | "
                  f"{r['read']:.0%} |")
    batch_forms(a.quick)
    live_streams(a.quick)
    symmetrization(a.quick)


def symmetrization(quick: bool) -> None:
    """The update with the covariances symmetrized at every update against every
    ``SYMMETRIZE_EVERY``-th (the default, :mod:`torchpromp.model.candidate_states`),
    alternated twice in one process, the live grid, every candidate updated."""
    from torchpromp.model import candidate_states

    every = candidate_states.SYMMETRIZE_EVERY
    print(f"\nThe downdate symmetrized at every update against every {every}th (the "
          "default): median update, live grid, every candidate, alternated twice\n")
    print(f"| data | observed DoFs | every update [s] | every {every}th [s] | ratio | max "
          "diff. of probs |")
    print("|---|---|---|---|---|---|")
    for name in ("two_agent, 3 DoFs",) if quick else ("toolbox", "two_agent"):
        model, times, values, dofs = case(name)
        runs: dict = {1: [], every: []}
        probs = {}
        for k in (1, every, 1, every):
            candidate_states.SYMMETRIZE_EVERY = k
            on = tp.PhaseEstimatingOnlineConditioner(model, dofs=dofs, timing_spacing=None,
                                                     prune_margin=None)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")        # the lag warning of a slow grid
                for j in range(3 + (8 if quick else 16)):
                    t0 = time.perf_counter()
                    on.update(float(times[j]), values[j])
                    if j >= 3:
                        runs[k].append(time.perf_counter() - t0)
            probs[k] = on.probs
        candidate_states.SYMMETRIZE_EVERY = every
        a, b = statistics.median(runs[1]), statistics.median(runs[every])
        print(f"| {name.split(',')[0]} | {len(dofs)} | {a:.4f} | {b:.4f} | {a / b:.2f} | "
              f"{float((probs[1] - probs[every]).abs().max()):.1e} |")


def live_streams(quick: bool) -> None:
    """Whole test demos streamed at their recording rate after 0.4 s of rest (the first
    sample repeated: a stream that starts before the human moves), default grid and
    thinning: every candidate updated (``prune_margin=None``) against the default pruning
    (:mod:`torchpromp.core.candidate_pruning`)."""
    print("\nA live stream: a whole test demo after 0.4 s at rest, the default (live) grid and "
          "thinning; "
          "every candidate updated against the default pruning (prune_margin=30)\n")
    print("| data | observed DoFs | stream [s] | compute, every candidate [s] | compute, "
          "pruned [s] | ratio | largest lag, pruned [s] | pairs kept at the end | "
          "max diff. of probs | same timing |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in ("toolbox", "two_agent, 3 DoFs") if quick else \
            ("toolbox", "two_agent, 3 DoFs", "two_agent"):
        model, times, values, dofs = case(name)
        dt = float(times[1] - times[0])
        lead = torch.arange(round(0.4 / dt), 0, -1, dtype=times.dtype) * -dt + times[0]
        t = torch.cat([lead, times])
        v = torch.cat([values[:1].expand(len(lead), -1), values])
        out = {}
        for margin in (None, 30.0):
            on = tp.PhaseEstimatingOnlineConditioner(model, dofs=dofs, prune_margin=margin)
            assert on.n_offsets == LIVE["n_offsets"]          # the default is the live grid
            busy, lag = 0.0, 0.0
            for tk, vk in zip(t, v):
                t0 = time.perf_counter()
                on.update(float(tk), vk)
                busy += time.perf_counter() - t0
                lag = max(lag, busy - float(tk - t[0]))
            out[margin] = (busy, lag, on.probs, on.phase_estimate, on.n_active)
        (b0, _, p0, e0, _), (b1, lag1, p1, e1, kept) = out[None], out[30.0]
        same = (e0.alpha, e0.t0, e0.component) == (e1.alpha, e1.t0, e1.component)
        total = len(on.speed_factors) * on.n_offsets * model.n_components
        print(f"| {name.split(',')[0]} | {len(dofs)} | {float(t[-1] - t[0]):.2f} | {b0:.2f} | "
              f"{b1:.2f} | {b0 / b1:.1f} | {lag1:.2f} | {kept} of {total} | "
              f"{float((p0 - p1).abs().max()):.1e} | {same} |")


def batch_forms(quick: bool) -> None:
    """The batch estimator on the first half of the streamed demo (the default thinning,
    refined): the timing likelihood in information form (the default where it applies)
    against the innovation form it replaced, best of 3 alternating runs each."""
    from torchpromp.core import information_form

    print("\n`tp.estimate_phase` on the first half of the test demo, default grid and "
          "thinning: information form against innovation form (best of "
          f"{1 if quick else 3})\n")
    print("| data | observed DoFs | samples | innovation [s] | information [s] | ratio | "
          "same estimate | max diff. of the log-marginals |")
    print("|---|---|---|---|---|---|---|---|")
    for name in ("toolbox", "two_agent"):
        model, times, values, dofs = case(name)
        n = len(times) // 2
        best, est = {True: math.inf, False: math.inf}, {}
        for _ in range(1 if quick else 3):
            for form in (False, True):
                information_form.INFORMATION_FORM = form
                t0 = time.perf_counter()
                est[form] = tp.estimate_phase(model, times[:n], values[:n], dofs=dofs)
                best[form] = min(best[form], time.perf_counter() - t0)
        information_form.INFORMATION_FORM = True
        same = (est[True].alpha == est[False].alpha and est[True].t0 == est[False].t0
                and est[True].component == est[False].component)
        diff = float((est[True].component_log_marginal
                      - est[False].component_log_marginal).abs().max())
        print(f"| {name} | {len(dofs)} | {n} | {best[False]:.2f} | {best[True]:.2f} | "
              f"{best[False] / best[True]:.1f} | {same} | {diff:.1e} |")


if __name__ == "__main__":
    main()
