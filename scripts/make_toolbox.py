"""Generate the toolbox data set (Sect. 4.3 of Maeda et al. 2017) shipped with torchpromp.

Writes ``tp.sim.toolbox(seed=0)`` -- 48 human-robot demos (15 plate handovers, label 0;
20 screw handovers, label 1; 13 holding the screwdriver, label 2), DoFs human_x/y/z (m,
observed) + robot_q1..7 (rad) -- to the packaged copy ``torchpromp/data/toolbox.npz``
with :meth:`Demonstrations.save` (there is no other copy); load it by name with
``tp.Demonstrations.load("toolbox")``.

Usage: ``python scripts/make_toolbox.py [--seed 0] [--out PATH ...]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from torchpromp.data.demonstrations import Demonstrations
from torchpromp.sim import toolbox

DEFAULT_OUT = [ROOT / "torchpromp" / "data" / "toolbox.npz"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, nargs="+", default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    demos = toolbox(seed=args.seed)
    dt = time.perf_counter() - t0
    for path in args.out:
        demos.save(path)  # permissions: 0o666 minus the umask, like open()
        back = Demonstrations.load(path)
        assert len(back) == len(demos) and back.dof_names == demos.dof_names
        assert all((a == b).all() for a, b in zip(back.trajectories, demos.trajectories))
        print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB)")
    counts = [int((demos.labels == k).sum()) for k in range(3)]
    print(f"{demos!r}; labels per task {counts}; generated in {dt:.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
