"""Analytic shrinkage (Ledoit-Wolf / OAS) vs the held-out selection of the regularization.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python bench/bench_shrinkage.py [--quick] [--json PATH]``.

The protocol and data of ``bench/bench_quality.py`` (its constants and LASA shape list are
imported): condition on the observed DoFs of held-out demos over the first 50 % of their
samples, predict the inferred DoFs over the whole demo, defaults otherwise (only
``n_components``, ``n_basis`` and ``reg_covar`` given). Compared: ``reg_covar="auto"``
(k-fold held-out predictive likelihood, :mod:`torchpromp.model.selection`),
``"ledoit_wolf"`` and ``"oas"`` (:mod:`torchpromp.core.analytic_shrinkage`; the noise
multiple still chosen by held-out likelihood with the covariances fixed).

Data: LASA (every shape, leave-one-out, x -> y), the three realistic scenarios at seed 0
(as in ``bench_quality.py``), and held-out synthetic sets not used anywhere else: the same
generators at other seeds, demo counts and coupling strengths (``HELD_OUT``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_quality import FRACTION, LEVELS, N_BASIS, REALISTIC, lasa_shapes

import torchpromp as tp
from torchpromp.pipeline.quality import (
    combine_quality,
    evaluate_quality,
    loo_quality,
)

torch.set_num_threads(1)

METHODS = ("auto", "ledoit_wolf", "oas")
#: held-out synthetic sets: (label, generator, keyword arguments); seeds never used elsewhere
HELD_OUT = (
    ("two_agent s7 (3 tasks, 12-18 demos, coupling 0.8)", "two_agent",
     {"seed": 7, "n_tasks": 3, "demos_per_task": (12, 18), "coupling": 0.8}),
    ("handover s11 (4-6 demos)", "handover_realistic",
     {"seed": 11, "demos_per_task": (4, 6)}),
    ("weak_coupling s5 (coupling 0.3)", "weak_coupling", {"seed": 5, "coupling": 0.3}),
)


class FitTimer:
    """Accumulates the wall time of every ``fit`` of the models a factory makes."""

    def __init__(self):
        self.total, self.count = 0.0, 0

    def factory(self, n_components: int, reg_covar: str):
        """``() -> InteractionProMP`` whose ``fit`` is timed."""
        def make():
            model = tp.InteractionProMP(n_components=n_components, n_basis=N_BASIS,
                                        reg_covar=reg_covar)
            fit = model.fit

            def timed(*args, **kwargs):
                t0 = time.perf_counter()
                out = fit(*args, **kwargs)
                self.total += time.perf_counter() - t0
                self.count += 1
                return out

            model.fit = timed
            return model
        return make


def run_lasa(shapes, reg_covar, timer) -> dict:
    per_shape = [loo_quality(tp.data.load_lasa(shapes=s, observed=(0,)),
                             timer.factory(1, reg_covar), FRACTION, LEVELS) for s in shapes]
    res = combine_quality(per_shape)
    res["label"] = f"LASA, {len(shapes)} shapes, LOO, K=1"
    return res


def run_generated(gen_name, kwargs, reg_covar, timer) -> dict:
    gen = getattr(tp.sim, gen_name)
    train, test = gen(split="train", **kwargs), gen(split="test", **kwargs)
    K = 1 if train.labels is None else int(torch.unique(train.labels).numel())
    res = evaluate_quality(train, test, timer.factory(K, reg_covar), FRACTION, LEVELS)
    res["label"] = f"{res['n_train']}/{res['n_test']}, K={K}"
    return res


def fmt(x, digits=3) -> str:
    """A number for the table (``-`` for None / non-finite)."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{digits}g}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="LASA: 4 shapes only")
    ap.add_argument("--no-lasa", action="store_true", help="skip LASA")
    ap.add_argument("--json", type=Path, default=None, help="write the results to this file")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    jobs = [] if args.no_lasa else [("LASA", None, None)]
    jobs += [(name, name, {"seed": 0}) for name in REALISTIC if hasattr(tp.sim, name)]
    jobs += [(label, gen, kw) for label, gen, kw in HELD_OUT]
    shapes = None if args.no_lasa else lasa_shapes(args.quick)

    rows, results, notes = [], [], []
    for label, gen, kw in jobs:
        for method in METHODS:
            timer = FitTimer()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    res = run_lasa(shapes, method, timer) if gen is None else \
                        run_generated(gen, kw, method, timer)
                except Exception as err:  # noqa: BLE001 -- a failing row is reported
                    notes.append(f"{label} / {method} failed: {type(err).__name__}: {err}")
                    continue
            fit_s = timer.total / max(timer.count, 1)
            cov = [100 * res["coverage"][a] for a in LEVELS]
            rows.append([label if method == METHODS[0] else "", res["label"]
                         if method == METHODS[0] else "", method, fmt(res["ratio_prior"]),
                         fmt(res["ratio_nn"]), " / ".join(f"{c:.0f}" if i < 2 else f"{c:.1f}"
                                                          for i, c in enumerate(cov)),
                         f"{fit_s:.2f}"])
            results.append({"dataset": label, "reg_covar": method,
                            "ratio_prior": res["ratio_prior"], "ratio_nn": res["ratio_nn"],
                            "rms_conditioned": res["rms_conditioned"],
                            "rms_prior": res["rms_prior"], "rms_nn": res["rms_nn"],
                            "coverage": {str(a): res["coverage"][a] for a in LEVELS},
                            "fit_seconds_mean": fit_s, "n_fits": timer.count})
            print(f"done: {label} / {method} ({time.perf_counter() - t_start:.0f} s)",
                  file=sys.stderr, flush=True)

    header = ["data set", "n_train/n_test", "reg_covar", "cond./prior RMS",
              "cond./NN RMS", "coverage 50 / 90 / 95 %", "fit [s]"]
    print(f"## reg_covar: held-out selection vs analytic shrinkage (observe the first "
          f"{FRACTION:.0%}, n_basis={N_BASIS})\n")
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join("---" for _ in header) + "|")
    for r in rows:
        print("| " + " | ".join(r) + " |")
    print("\nfit [s]: mean wall time of one fit (incl. the provisional fit and the noise / "
          "regularization selection), 1 torch thread")
    for n in notes:
        print(f"note: {n}")
    wall = time.perf_counter() - t_start
    print(f"\nwall time: {wall:.1f} s ({'quick' if args.quick else 'full'})")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"rows": results, "notes": notes, "wall_s": wall},
                                        indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
