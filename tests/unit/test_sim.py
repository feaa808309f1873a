"""Tests of the synthetic scenarios (torchpromp.sim)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import torch

from torchpromp import sim
from torchpromp.data.demonstrations import Demonstrations
from torchpromp.robotics.kinematics import load_robot
from torchpromp.sim.human import dropout_mask, jitter_knots, min_jerk, min_jerk_profile
from torchpromp.sim.planar_arm import PLANAR_START, PLANAR_TARGETS, PlanarArm

ROOT = Path(__file__).resolve().parents[2]
LWR_SCENARIOS = ["reaching", "handover", "toolbox", "pole"]
HUMAN = ["human_x", "human_y", "human_z"]
ROBOT = [f"robot_q{i}" for i in range(1, 8)]


@pytest.fixture(scope="module")
def robot():
    return load_robot("kuka_lwr4")


@pytest.fixture(scope="module")
def data():
    """Every scenario once, with its default options and seed 0."""
    return {name: getattr(sim, name)(seed=0) for name in
            ["reaching", "handover", "toolbox", "pole", "letter_a", "planar_arm"]}


def fk(robot, q):
    with torch.no_grad():
        return robot(q)


def same(a: Demonstrations, b: Demonstrations, atol: float = 0.0) -> bool:
    """Equal demos; trajectories bit for bit, or to ``atol`` where the simulator's inverse
    kinematics may round differently (its BLAS kernels' last bits differ between CPUs:
    8e-15 rad between the shipped file and a regeneration on an AMD EPYC CI machine,
    while a stale file differs by far more)."""
    def eq(x, y):
        return torch.equal(x, y) if atol == 0.0 else torch.allclose(x, y, rtol=0, atol=atol)

    return (len(a) == len(b) and a.lengths == b.lengths
            and all(eq(x, y) for x, y in zip(a.trajectories, b.trajectories))
            and all(torch.equal(x, y) for x, y in zip(a.times, b.times))
            and torch.equal(a.labels, b.labels))


# ============================================================================ seeding
@pytest.mark.parametrize("name", ["reaching", "handover", "toolbox", "pole", "letter_a"])
def test_seeded_determinism(name, data):
    fn = getattr(sim, name)
    again = fn(seed=0)
    assert same(data[name], again)
    other = fn(seed=1)
    assert not same(data[name], other)
    gen = fn(seed=np.random.default_rng(0))  # a Generator is accepted as the seed
    assert same(data[name], gen)


def test_planar_arm_seed_only_matters_with_noise():
    assert same(sim.planar_arm(seed=0), sim.planar_arm(seed=5))
    a = sim.planar_arm(seed=0, n_per_target=2, target_noise=0.01)
    b = sim.planar_arm(seed=1, n_per_target=2, target_noise=0.01)
    assert not same(a, b)


# ============================================================================ structure
def test_counts(data):
    tb = data["toolbox"]
    assert len(tb) == 48
    assert [int((tb.labels == k).sum()) for k in range(3)] == [15, 20, 13]
    assert len(data["pole"]) == 28
    assert [int((data["pole"].labels == k).sum()) for k in range(2)] == [14, 14]
    assert len(data["reaching"]) == 9
    assert torch.equal(data["reaching"].labels, torch.arange(9))
    test = sim.reaching(seed=0, split="test")
    assert len(test) >= 10 and len(test) == len(sim.reaching_targets("test"))
    assert sim.reaching_targets("all").shape == (20, 3)
    assert len(sim.reaching(seed=0, repeats=2)) == 18
    assert len(data["handover"]) == 20
    assert len(sim.planar_arm(split="train")) == 4
    assert sim.planar_arm(split="test").labels.tolist() == [4]
    with pytest.raises(ValueError):
        sim.reaching_targets("val")


def test_toolbox_is_shuffled(data):
    labels = data["toolbox"].labels
    assert not torch.equal(labels, labels.sort().values)
    unshuffled = sim.toolbox(seed=0, shuffle=False)
    assert torch.equal(unshuffled.labels, unshuffled.labels.sort().values)


@pytest.mark.parametrize("name", LWR_SCENARIOS)
def test_lwr_shapes_names_observed(name, data):
    d = data[name]
    assert d.dof_names == HUMAN + ROBOT
    assert d.observed == [0, 1, 2]
    assert d.inferred == list(range(3, 10))
    assert d.n_dofs == 10
    for y, t in zip(d.trajectories, d.times):
        assert y.dtype == torch.float64 and y.shape == (t.shape[0], 10)
        assert 50 <= y.shape[0] <= 200
        assert t[0] == 0 and 1.5 < float(t[-1]) < 4.0
        dt = torch.diff(t)
        assert torch.allclose(dt, torch.full_like(dt, 1 / 50))
    assert d.labels is not None and d.targets.shape == (len(d), 3)


def test_letter_a_and_planar_arm_shapes(data):
    a = data["letter_a"]
    assert a.dof_names == ["x", "y"] and a.observed == [0] and a.inferred == [1]
    assert len(a) == 12 and all(n <= 200 for n in a.lengths)
    p = data["planar_arm"]
    assert p.dof_names == ["q1", "q2", "q3", "u1", "u2", "u3"] and p.observed == [0, 1, 2]
    assert p.labels.tolist() == [0, 1, 2, 3] and p.lengths == [201] * 4


def test_save_load_round_trip(tmp_path, data):
    path = tmp_path / "pole.npz"
    data["pole"].save(path)
    assert same(Demonstrations.load(path), data["pole"])


def test_shipped_toolbox_file_is_current(data):
    for path in (ROOT / "torchpromp" / "data" / "toolbox.npz",):
        shipped = Demonstrations.load(path)
        assert same(shipped, data["toolbox"], atol=1e-10), f"{path} is stale: run scripts/make_toolbox.py"
        assert shipped.dof_names == HUMAN + ROBOT and shipped.observed == [0, 1, 2]
        assert path.stat().st_size < 1_000_000


# ============================================================================ robot
@pytest.mark.parametrize("name", LWR_SCENARIOS)
def test_robot_within_joint_limits(name, data, robot):
    lim = robot.joint_limits
    for y in data[name].trajectories:
        q = y[:, 3:]
        assert bool(((q >= lim[:, 0]) & (q <= lim[:, 1])).all())
        # smooth: no jumps between samples (50 Hz) larger than 0.1 rad
        assert float(torch.diff(q, dim=0).abs().max()) < 0.1


@pytest.mark.parametrize("name", ["reaching", "handover"])
def test_robot_and_human_end_at_the_target(name, data, robot):
    d = data[name]
    for y, target in zip(d.trajectories, d.targets):
        flange_end = fk(robot, y[-1, 3:])
        assert float(torch.linalg.vector_norm(flange_end - target)) < 0.01
        # the human's (noisy) wrist ends there as well: mocap noise is ~2 mm per axis
        assert float(torch.linalg.vector_norm(y[-1, :3] - target)) < 0.015
        # and both start apart from it
        assert float(torch.linalg.vector_norm(y[0, :3] - target)) > 0.2


def test_reaching_targets_geometry(data):
    tr, te = sim.reaching_targets("train"), sim.reaching_targets("test")
    assert tr.shape == (9, 3) and te.shape[0] >= 10
    center = np.array([0.55, 0.0, 0.25])
    for pts in (tr, te):
        r = np.linalg.norm(pts[:, :2] - center[:2], axis=1)
        assert r.max() <= 0.15 + 1e-12          # inside the 30 cm circle
        assert np.allclose(pts[:, 2], 0.25)
    assert np.linalg.norm(tr[:, None] - te[None], axis=-1).min() > 0.02  # distinct points
    d = data["reaching"]
    assert torch.allclose(d.targets, torch.as_tensor(tr)[d.labels])


def test_toolbox_robot_goes_to_the_human(data, robot):
    d = data["toolbox"]
    for y, lab, c in zip(d.trajectories, d.labels, d.targets):
        p = fk(robot, y[:, 3:])
        if lab in (0, 1):     # plate / screw: the robot's flange ends at the human's hand
            assert float(torch.linalg.vector_norm(p[-1] - c)) < 0.01
        else:                 # holding the tool: the robot meets the hand at C mid-demo
            assert float(torch.linalg.vector_norm(p - c, dim=-1).min()) < 0.01
            assert float(torch.linalg.vector_norm(p[-1] - c)) > 0.1


def test_toolbox_tasks_differ_in_order(data):
    """Same places, different order: at 40 % of the motion the screw task is down at the
    toolbox, the hold task already near the handover point, the plate task in between."""
    d = data["toolbox"]
    stats = {0: [], 1: [], 2: []}
    for y, z, lab, c in zip(d.trajectories, d.phases(), d.labels, d.targets):
        i = int(torch.searchsorted(z, torch.tensor(0.4, dtype=torch.float64)))
        stats[int(lab)].append((float(y[i, 2]), float(torch.linalg.vector_norm(y[i, :3] - c))))
    z40 = {k: np.mean([s[0] for s in v]) for k, v in stats.items()}
    dist40 = {k: np.mean([s[1] for s in v]) for k, v in stats.items()}
    assert z40[1] < z40[0] - 0.05 and z40[1] < z40[2] - 0.05      # screw: down at the box
    assert dist40[2] < dist40[0] - 0.05                            # hold: near C early
    # but the handover zones of the tasks overlap
    C = d.targets
    for a in range(3):
        for b in range(a + 1, 3):
            ca, cb = C[d.labels == a], C[d.labels == b]
            assert float(torch.cdist(ca, cb).min()) < 0.05


def test_pole_is_multimodal_and_avoids_the_pole(data, robot):
    d = data["pole"]
    geo = sim.pole_geometry()
    center = torch.tensor(geo["center"], dtype=torch.float64)
    both = d.targets[:, 1].abs() < 0.05
    assert int(both.sum()) == 6
    assert int((both & (d.labels == 0)).sum()) == 3
    for y, lab, target in zip(d.trajectories, d.labels, d.targets):
        p = fk(robot, y[:, 3:])
        dist = torch.linalg.vector_norm(p[:, :2] - center, dim=-1)
        assert float(dist.min()) > geo["radius"] + 0.03
        assert float(torch.linalg.vector_norm(p[-1] - target)) < 0.01
        near = (p[:, 0] - center[0]).abs() < 0.03       # passing beside the pole
        side = p[near, 1]
        assert bool((side > 0).all()) if lab == 0 else bool((side < 0).all())
    # the same human position leads to very different robot motions (q1 at mid-demo)
    mid_q1 = torch.stack([y[y.shape[0] // 2, 3] for y in d.trajectories])
    assert float(mid_q1[both & (d.labels == 0)].min()) > float(mid_q1[both & (d.labels == 1)].max())


# ============================================================================ human model
def test_min_jerk_profile():
    tau = np.linspace(0, 1, 101)
    s, ds, dds = min_jerk_profile(tau)
    assert s[0] == 0 and s[-1] == 1 and np.all(np.diff(s) >= 0)
    assert ds[0] == 0 and ds[-1] == 0 and dds[0] == 0 and dds[-1] == 0
    assert np.isclose(ds.max(), 1.875)                       # peak velocity 15/8 at tau 0.5
    p0, p1 = np.array([0.0, 1.0, 2.0]), np.array([1.0, -1.0, 3.0])
    t = np.linspace(0, 2, 41)
    y = min_jerk(np.stack([p0, p1]), [0.0, 2.0], t)
    assert np.allclose(y, p0 + (p1 - p0) * min_jerk_profile(t / 2)[0][:, None])


def test_min_jerk_via_points_and_stops():
    pts = np.array([[0.0, 0.0], [0.3, 0.2], [0.5, -0.1], [0.9, 0.0]])
    knots = np.array([0.0, 0.8, 1.5, 2.4])
    t = np.linspace(0, 2.4, 2401)
    y = min_jerk(pts, knots, t)
    v = min_jerk(pts, knots, t, derivative=1)
    a = min_jerk(pts, knots, t, derivative=2)
    for k, tk in zip(range(4), knots):
        assert np.allclose(min_jerk(pts, knots, [tk]), pts[k], atol=1e-12)
    assert np.allclose(v[[0, -1]], 0, atol=1e-10) and np.allclose(a[[0, -1]], 0, atol=1e-9)
    assert np.linalg.norm(min_jerk(pts, knots, [0.8], derivative=1)) > 0.05  # passes through
    # velocity is the derivative of the position (and continuous at the via points)
    assert np.allclose(np.gradient(y, t, axis=0)[1:-1], v[1:-1], atol=1e-5)
    for tk in knots[1:-1]:          # C4 at the via points: velocity, acceleration continuous
        for order in (1, 2):
            left, right = (min_jerk(pts, knots, [tk + e], derivative=order) for e in (-1e-9, 1e-9))
            assert np.allclose(left, right, atol=1e-6)
    vs = min_jerk(pts, knots, knots, stops=[1, 2], derivative=1)
    assert np.allclose(vs, 0, atol=1e-10)                    # comes to rest at stops
    # a dwell: two equal stop points hold still in between
    dwell = min_jerk(pts[[0, 1, 1, 3]], knots, np.linspace(0.8, 1.5, 8), stops=[1, 2])
    assert np.allclose(dwell, pts[1])


def test_human_reach_starts_and_ends_at_rest(data):
    """Noise-free human motions start and end with zero velocity (min-jerk)."""
    d = sim.reaching(seed=0, noise=0.0)
    for y, t in zip(d.trajectories, d.times):
        v = torch.diff(y[:, :3], dim=0) / torch.diff(t)[:, None]
        speed = torch.linalg.vector_norm(v, dim=-1)
        assert float(speed[0]) < 0.01 and float(speed[-1]) < 0.01
        assert float(speed.max()) > 0.3


def test_mocap_noise_level():
    clean, noisy = sim.handover(seed=0, noise=0.0), sim.handover(seed=0)
    res = torch.cat([a[:, :3] - b[:, :3] for a, b in zip(noisy.trajectories, clean.trajectories)])
    assert 0.0015 < float(res.std()) < 0.0025
    assert all(torch.equal(a[:, 3:], b[:, 3:]) for a, b in zip(noisy.trajectories,
                                                                 clean.trajectories))


def test_durations_vary_by_about_15_percent(data):
    dur = data["toolbox"].durations
    assert float(dur.min()) >= 3.0 * 0.85 - 0.02 and float(dur.max()) <= 3.0 * 1.15 + 0.02
    assert float(dur.max() - dur.min()) > 0.3
    kn = jitter_knots(np.random.default_rng(0), [0.0, 0.5, 1.0], 2.0)
    assert kn[0] == 0 and np.isclose(kn[-1], 2.0) and 0.9 < kn[1] < 1.1


def test_dropouts_make_ragged_lengths_without_nan(data):
    full = data["toolbox"]
    d = sim.toolbox(seed=0, dropout=0.2)
    assert len(set(d.lengths)) > 1
    assert all(n < m for n, m in zip(d.lengths, full.lengths))
    assert 0.7 < sum(d.lengths) / sum(full.lengths) < 0.9
    assert all(bool(torch.isfinite(y).all()) for y in d.trajectories)
    assert torch.allclose(d.durations, full.durations)   # first and last samples kept
    assert torch.equal(d.labels, full.labels)
    mask = dropout_mask(np.random.default_rng(0), 100, 0.5)
    assert mask[0] and mask[-1] and 20 < mask.sum() < 80
    with pytest.raises(ValueError):
        dropout_mask(np.random.default_rng(0), 10, 1.0)


# ============================================================================ letter a
def test_letter_a_obstacle_intersects_the_mean_letter(data):
    d = data["letter_a"]
    grid = torch.linspace(0, 1, 200, dtype=torch.float64)
    mean = torch.stack([
        torch.stack([torch.as_tensor(np.interp(grid, z, y[:, j])) for j in range(2)], -1)
        for y, z in zip(d.trajectories, d.phases())]).mean(0)
    obs = sim.letter_a_obstacle()
    c = torch.tensor(obs["center"], dtype=torch.float64)
    dist = torch.linalg.vector_norm(mean - c, dim=-1)
    assert float(dist.min()) < 0.5 * obs["radius"]
    assert float(dist.max()) > 5 * obs["radius"]           # but only a small part of it
    # the demos vary: spread across demos of a few hundredths of the letter's size
    ends = torch.stack([y[-1] for y in d.trajectories])
    assert 0.02 < float(ends.std(0).max()) < 0.3


# ============================================================================ planar arm
def test_planar_inverse_then_forward_dynamics():
    arm = PlanarArm()
    g = torch.Generator().manual_seed(0)
    q, qd, qdd = (torch.randn(64, 3, generator=g, dtype=torch.float64) * s for s in (1.5, 2, 5))
    u = arm.inverse_dynamics(q, qd, qdd)
    assert u.shape == (64, 3)
    assert float((arm.forward_dynamics(q, qd, u) - qdd).abs().max()) < 1e-8
    M = arm.mass_matrix(q)
    assert torch.allclose(M, M.transpose(-1, -2))
    assert bool((torch.linalg.eigvalsh(M) > 0).all())


def test_planar_newton_euler_matches_lagrangian():
    """Independent check: tau = d/dt dL/dqd - dL/dq with L = T - V by autograd."""
    arm = PlanarArm()

    def lagrangian(q, qd):
        th, w = torch.cumsum(q, 0), torch.cumsum(qd, 0)
        L, p, v = 0.0, torch.zeros(2, dtype=torch.float64), torch.zeros(2, dtype=torch.float64)
        for i in range(3):
            e = torch.stack([torch.cos(th[i]), torch.sin(th[i])])
            de = torch.stack([-torch.sin(th[i]), torch.cos(th[i])]) * w[i]
            pc, vc = p + arm.com[i] * e, v + arm.com[i] * de
            L = L + 0.5 * arm.masses[i] * vc.dot(vc) + 0.5 * arm.inertia[i] * w[i] ** 2 \
                - arm.masses[i] * arm.gravity * pc[1]
            p, v = p + arm.lengths[i] * e, v + arm.lengths[i] * de
        return L

    from torch.func import grad, jacrev

    q = torch.tensor([0.3, -0.7, 1.1], dtype=torch.float64)
    qd = torch.tensor([0.5, 1.2, -0.8], dtype=torch.float64)
    qdd = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    dl_dqd = grad(lagrangian, argnums=1)
    tau = (jacrev(dl_dqd, argnums=1)(q, qd) @ qdd + jacrev(dl_dqd, argnums=0)(q, qd) @ qd
           - grad(lagrangian, argnums=0)(q, qd))
    assert torch.allclose(arm.inverse_dynamics(q, qd, qdd), tau, atol=1e-10)
    # gravity alone: holding the arm horizontal needs sum m_i g x_ci at joint 1
    u = arm.inverse_dynamics(torch.zeros(3), torch.zeros(3), torch.zeros(3))
    x_c = torch.tensor([0.25, 0.7, 1.05], dtype=torch.float64)
    assert torch.isclose(u[0], (arm.masses * arm.gravity * x_c).sum())


def test_planar_rollout_tracks_with_ideal_torques(data):
    arm = PlanarArm()
    d = data["planar_arm"]
    y, t = d.trajectories[0], d.times[0]
    q_ref, u = y[:, :3], y[:, 3:]
    dt = float(t[1] - t[0])
    assert torch.allclose(q_ref[0], torch.tensor(PLANAR_START, dtype=torch.float64))
    end = arm.forward_kinematics(q_ref[-1])
    assert torch.allclose(end, torch.tensor(PLANAR_TARGETS["rA"], dtype=torch.float64))
    qd0 = torch.zeros(3, dtype=torch.float64)
    q_ff = arm.rollout(q_ref[0], qd0, u, dt, q_ref=q_ref)
    assert q_ff.shape == q_ref.shape
    assert float((q_ff - q_ref).abs().max()) < 1e-3
    q_pd = arm.rollout(q_ref[0], qd0, torch.zeros_like(u), dt, q_ref=q_ref)
    e_pd = torch.linalg.vector_norm(arm.forward_kinematics(q_pd) - arm.forward_kinematics(q_ref),
                                    dim=-1)
    assert float(e_pd.pow(2).mean().sqrt()) > 0.05   # low gains: PD alone sags under gravity
    # the end point moves on a straight line
    p = arm.forward_kinematics(q_ref)
    p0, p1 = p[0], p[-1]
    dirn = (p1 - p0) / torch.linalg.vector_norm(p1 - p0)
    off = (p - p0) - ((p - p0) @ dirn)[:, None] * dirn
    assert float(off.abs().max()) < 1e-9


# ============================================================================ time scale
def test_time_scale(data):
    d = data["reaching"]
    before = [y.clone() for y in d.trajectories], [t.clone() for t in d.times]
    fast = sim.time_scale(d, 2.0)
    assert torch.allclose(fast.durations, d.durations / 2)
    assert all(torch.equal(a, b) for a, b in zip(fast.trajectories, d.trajectories))
    assert fast.dof_names == d.dof_names and fast.observed == d.observed
    assert torch.equal(fast.labels, d.labels) and torch.equal(fast.targets, d.targets)
    assert all(torch.equal(a, b) for a, b in zip(before[0], d.trajectories))
    assert all(torch.equal(a, b) for a, b in zip(before[1], d.times))
    fast.trajectories[0][0, 0] = 99.0           # no shared storage with the input
    assert d.trajectories[0][0, 0] != 99.0
    slow = sim.time_scale(d, 0.75, resample=True)
    assert torch.allclose(slow.durations, d.durations / 0.75, atol=0.02)
    assert torch.allclose(torch.diff(slow.times[0]), torch.tensor(0.02, dtype=torch.float64))
    assert slow.lengths[0] > d.lengths[0]
    assert torch.allclose(slow.trajectories[0][-1], d.trajectories[0][-1], atol=0.02)
    for f in (0.0, -1.0):
        with pytest.raises(ValueError):
            sim.time_scale(d, f)


# ============================================================================ speed
@pytest.mark.parametrize("name", ["reaching", "handover", "toolbox", "pole", "letter_a",
                                  "planar_arm"])
def test_generation_is_fast(name, data):
    t0 = time.perf_counter()
    getattr(sim, name)(seed=3)
    assert time.perf_counter() - t0 < 5.0
