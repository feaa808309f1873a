"""Shared test fixtures: thread setting and synthetic data factories.

Factories are exposed as fixtures that return the plain function, so a test calls them
with its own arguments (``def test_x(three_task_demos): demos = three_task_demos(seed=2)``).
Every factory is deterministic in its ``seed``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import settings

import torchpromp as tp

# fixed seeds everywhere: property tests draw the same examples in every run (and keep no
# example database between runs), so a result never depends on an earlier run
settings.register_profile("torchpromp", derandomize=True, database=None)
settings.load_profile("torchpromp")


# --------------------------------------------------------------------------- threads
@pytest.fixture(scope="module")
def one_thread():
    """Run a module on one intra-op thread (restored afterwards): tests doing many tiny torch
    ops are much faster single-threaded on a small, shared machine. Module-scoped so that
    module-scoped fits can depend on it; use ``pytestmark = pytest.mark.usefixtures(
    "one_thread")`` for a whole module."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


# --------------------------------------------------------------------------- helpers
def min_jerk(z):
    """Minimum-jerk position profile ``10 z^3 - 15 z^4 + 6 z^5`` over the phase z in [0, 1]."""
    return 10 * z ** 3 - 15 * z ** 4 + 6 * z ** 5


def smooth_demos(M=6, D=3, seed=0, scale=1.0):
    """M ragged (T = 30 + 3 i) smooth D-DoF demos, a list of float64 tensors ``(T, D)``."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(M):
        T = 30 + 3 * i
        z = np.linspace(0, 1, T)
        y = np.stack([np.sin((d + 1) * z + 0.2 * rng.normal()) + 0.1 * i * z
                      for d in range(D)], 1)
        out.append(torch.tensor(y * scale))
    return out


def three_task_demos(seed=0, n_per_task=12, rate=40.0, robot_dofs=4, human_scale=(1.0, 1.0, 1.0),
                     extra_robot=0):
    """Three reaching tasks of a human (3 DoFs, metres) and a robot (``robot_dofs`` joints,
    radians), labelled 0, 1, 2. Ragged lengths (durations 2-3 s at ``rate`` Hz), timing
    jitter, 2 mm noise; the robot's goal depends linearly on the human's target.

    ``human_scale`` multiplies the human DoFs (e.g. 1000: that DoF in millimetres);
    ``extra_robot`` adds more robot joints (for the high-dimensional case).
    """
    rng = np.random.default_rng(seed)
    rest = np.array([1.0, 0.25, 0.15])
    targets = np.array([[0.62, 0.00, 0.30], [0.72, 0.40, 0.24], [0.50, -0.30, 0.36]])
    Q = robot_dofs + extra_robot
    home = rng.uniform(-1.0, 1.0, size=Q)
    # the robot's joint motion per task and its (linear) dependence on the human target
    motion = rng.uniform(-1.2, 1.2, size=(3, Q))
    gain = rng.normal(size=(Q, 3)) * 2.0
    trajs, times, labels = [], [], []
    for task in range(3):
        for _ in range(n_per_task):
            dur = rng.uniform(2.0, 3.0)
            T = round(dur * rate) + 1
            t = np.linspace(0.0, dur, T)
            z = t / dur
            gamma = rng.uniform(0.9, 1.1)             # timing variability
            s = min_jerk(z ** gamma)
            start = rest + rng.normal(size=3) * 0.01
            goal = targets[task] + rng.normal(size=3) * 0.03
            height = 0.08 + 0.02 * rng.normal()
            human = start + s[:, None] * (goal - start)
            human[:, 2] += height * np.sin(np.pi * z ** gamma)
            human += rng.normal(size=human.shape) * 0.002
            q_goal = home + motion[task] + gain @ (goal - targets[task])
            robot = home + s[:, None] * (q_goal - home)
            robot += 0.05 * np.sin(2 * np.pi * z)[:, None] * rng.normal(size=Q) * 0.3
            robot += rng.normal(size=robot.shape) * 0.002
            trajs.append(np.concatenate([human * np.asarray(human_scale), robot], 1))
            times.append(t)
            labels.append(task)
    names = ["human_x", "human_y", "human_z"] + [f"robot_q{i + 1}" for i in range(Q)]
    return tp.Demonstrations(trajs, times=times, dof_names=names, observed=[0, 1, 2],
                             labels=labels)


def two_task_demos(seed=0, n_per_task=(5, 5), T=(40, 55)):
    """Two tasks, D = 3 (1 observed "human" DoF ``h``, 2 "robot" DoFs), ragged, labelled."""
    rng = np.random.default_rng(seed)
    trajs, times, labels = [], [], []
    for k, n in enumerate(n_per_task):
        for _ in range(n):
            Ti = int(rng.integers(*T))
            z = np.linspace(0, 1, Ti)
            a = rng.normal(1.0, 0.2)
            h = a * np.sin(np.pi * z) if k == 0 else a * z ** 2
            r1 = 0.5 * a * np.cos(np.pi * z) + (k * 0.8)
            r2 = (-1) ** k * a * z + 0.05 * rng.normal(size=Ti)
            y = np.stack([h + 0.01 * rng.normal(size=Ti), r1, r2], 1)
            trajs.append(y)
            times.append(np.arange(Ti) * 0.02)
            labels.append(k)
    return tp.Demonstrations(trajs, times, dof_names=["h", "r1", "r2"], observed=["h"],
                             labels=labels)


def demos_from_weights(W, D, N, seed, lengths=(25, 90), irregular=True, duration=3.0):
    """Trajectories generated exactly from DoF-major ProMP weights ``W (M, D*N)``.

    Each demo has ``T ~ U[lengths)`` samples at sorted uniform random times in
    ``[0, duration]`` (``irregular``) or equally spaced ones. Returns
    ``(trajectories, phases, times)``: lists of ``(T, D)``, ``(T,)``, ``(T,)`` tensors.
    """
    rng = np.random.default_rng(seed)
    basis = tp.RBFBasis(N)
    trajs, phases, times = [], [], []
    for w in W:
        T = int(rng.integers(*lengths))
        if irregular:
            t = np.sort(rng.uniform(0.0, duration, size=T))
        else:
            t = np.linspace(0.0, duration, T)
        z = torch.tensor((t - t[0]) / (t[-1] - t[0]))
        trajs.append(basis(z) @ torch.as_tensor(w).reshape(D, N).T)
        phases.append(z)
        times.append(torch.tensor(t))
    return trajs, phases, times


def sine_task_demos(seed, D=5, observed=(0, 1), n_tasks=3, per_task=8, lengths=(40, 70)):
    """``n_tasks`` tasks of ``per_task`` ragged demos (T uniform in ``lengths``), DoF j of
    task k ``a_j sin((k + 1) pi t + j)`` with ``a_j ~ 1 + 0.1 N(0, 1)``, 1 % noise:
    :class:`torchpromp.Demonstrations` with the given ``observed`` DoFs."""
    import torchpromp as tp

    rng = np.random.default_rng(seed)
    trajs = []
    for task in range(n_tasks):
        for _ in range(per_task):
            T = int(rng.integers(*lengths))
            t = np.linspace(0, 1, T)
            a = 1 + 0.1 * rng.normal(size=D)
            x = np.stack([a[j] * np.sin((task + 1) * np.pi * t + j) for j in range(D)], 1)
            trajs.append(x + 0.01 * rng.normal(size=(T, D)))
    return tp.Demonstrations(trajs, observed=list(observed))


def human_robot_traces(n=10, seed=5, first=40, step=3, P=2):
    """``n`` two-task traces ``(T_i, P + 2)`` (``T_i = first + step * i``, float64): P human
    DoFs (a shifted sine, a ramp, a parabola) and 2 robot DoFs, one driven by the human's
    first, 1 % noise; demo ``i`` is task ``i % 2``."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for i in range(n):
        T = first + step * i
        t = torch.linspace(0, 1, T, dtype=torch.float64)
        a = torch.randn(3, generator=g, dtype=torch.float64)
        task = i % 2
        h = torch.stack([torch.sin(math.pi * t) * (1 + 0.3 * a[0]) + task,
                         t * (1 + 0.2 * a[1]), t.pow(2) * a[2]], -1)[:, :P]
        r = torch.stack([h[:, 0] * 0.8 + 0.2 * a[2] * t, torch.cos(2 * t + task)], -1)
        out.append(torch.cat([h, r], -1)
                   + 0.01 * torch.randn(T, P + 2, generator=g, dtype=torch.float64))
    return out


def handover_fit(seed):
    """A K=3, N=10 model fitted on ``tp.sim.handover_realistic(seed)`` and that scenario's
    test split: ``(model, test)``."""
    import torchpromp as tp

    train = tp.sim.handover_realistic(seed=seed)
    test = tp.sim.handover_realistic(seed=seed, split="test")
    return tp.InteractionProMP(3, n_basis=10, random_state=0).fit(train), test


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="session")
def make_handover_fit():
    """:func:`handover_fit` (seed) -> (model, test demos)."""
    return handover_fit


@pytest.fixture(scope="session")
def make_human_robot_traces():
    """:func:`human_robot_traces` (n, seed, first, step, P) -> list of traces."""
    return human_robot_traces


@pytest.fixture(scope="session")
def make_sine_demos():
    """:func:`sine_task_demos` (seed, D, observed, n_tasks, per_task, lengths)."""
    return sine_task_demos


@pytest.fixture(scope="session")
def make_smooth_demos():
    """:func:`smooth_demos` (M, D, seed, scale) -> list of ragged smooth tensors."""
    return smooth_demos


@pytest.fixture(scope="session")
def make_three_task_demos():
    """:func:`three_task_demos`: a labelled three-task human-robot :class:`Demonstrations`."""
    return three_task_demos


@pytest.fixture(scope="session")
def make_two_task_demos():
    """:func:`two_task_demos`: a labelled two-task 3-DoF :class:`Demonstrations`."""
    return two_task_demos


@pytest.fixture(scope="session")
def make_demos_from_weights():
    """:func:`demos_from_weights`: exact ProMP trajectories from given weights."""
    return demos_from_weights


def check_figures(res, out_dir):
    """Every figure an experiment lists exists, is a PNG image and is not blank."""
    import matplotlib.image

    assert res["figures"], "no figure listed"
    for name in res["figures"]:
        path = out_dir / name
        assert path.suffix == ".png", name
        img = matplotlib.image.imread(path)
        assert img.ndim == 3 and min(img.shape[:2]) >= 100, (name, img.shape)
        assert float(img[..., :3].std()) > 0.01, f"{name} is blank"


@pytest.fixture(scope="module")
def arm_model(one_thread):
    """``(arm, train, model)``: the planar arm, its train split and a K=1 model of it
    (the inverse-dynamics tests)."""
    import warnings

    from torchpromp import sim

    arm = sim.PlanarArm()
    train = sim.planar_arm(split="train", arm=arm)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tp.DegenerateComponentWarning)
        model = tp.InteractionProMP(n_components=1, n_basis=20, n_init=1).fit(train)
    return arm, train, model
