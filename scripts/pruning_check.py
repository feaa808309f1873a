"""Does the streaming conditioner's pruning change the estimate on natural streams?

Run: ``OMP_NUM_THREADS=1 .venv/bin/python scripts/pruning_check.py NAME [margins] [n]``
(NAME: toolbox, handover_realistic, two_agent or weak_coupling; margins comma-separated,
default 30; n test demos, default 12). Each test demo is streamed after 0.4 s at rest (its
first sample repeated), its first 3 observed DoFs, with ``prune_margin=None`` and with each
margin; at 30 / 60 / 100 % of the stream the component, speed and start (and ``probs`` to
1e-6) are compared. Prints the number of checks, the mismatches and the compute [s]
(docs/notes/phase_estimation.md, "Live streams").
"""

from __future__ import annotations

import logging
import sys
import time
import warnings

import torch

import torchpromp as tp


def main() -> None:
    name = sys.argv[1]
    margins = [float(m) for m in (sys.argv[2] if len(sys.argv) > 2 else "30").split(",")]
    n = int(sys.argv[3]) if len(sys.argv) > 3 else 12
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    logging.disable(logging.WARNING)
    if name == "toolbox":
        train, test, K = tp.sim.toolbox(0), tp.sim.toolbox(1), 3
    else:
        gen = getattr(tp.sim, name)
        train, test = gen(seed=11, split="train"), gen(seed=11, split="test")
        K = len({int(v) for v in train.labels})
    model = tp.InteractionProMP(n_components=K, n_basis=20).fit(train)
    dofs = list(test.observed)[:3]
    print(f"{name}: timing temperature {model.timing_temperature_}")
    wrong = dict.fromkeys(margins, 0)
    busy = dict.fromkeys([None, *margins], 0.0)
    checks = 0
    for i in range(min(n, len(test))):
        times, values = test.times[i], test.trajectories[i][:, dofs]
        dt = float(times[1] - times[0])
        lead = torch.arange(round(0.4 / dt), 0, -1, dtype=times.dtype) * -dt + times[0]
        t = torch.cat([lead, times])
        v = torch.cat([values[:1].expand(len(lead), -1), values])
        marks = {int(len(t) * f) - 1 for f in (0.3, 0.6, 1.0)}
        runs = {}
        for margin in [None, *margins]:
            on = tp.PhaseEstimatingOnlineConditioner(model, dofs=dofs, prune_margin=margin)
            out = []
            for j, (tk, vk) in enumerate(zip(t, v)):
                start = time.perf_counter()
                on.update(float(tk), vk)
                busy[margin] += time.perf_counter() - start
                if j in marks:
                    e = on.phase_estimate
                    out.append(((e.component, e.alpha, e.t0), on.probs.clone()))
            runs[margin] = out
        checks += len(marks)
        for margin in margins:
            for (a, pa), (b, pb) in zip(runs[None], runs[margin]):
                if a != b or float((pa - pb).abs().max()) > 1e-6:
                    wrong[margin] += 1
                    print(f"  demo {i}, margin {margin}: {a} against {b}")
    print(f"{name}: {checks} checks, mismatches {wrong}, compute [s] "
          f"{ {str(k): round(s, 1) for k, s in busy.items()} }")


if __name__ == "__main__":
    main()
