"""Quaternion DoFs (``torchpromp.data.orientation``): found, their sign flips and
hemispheres named (``fit`` warns), and made continuous without changing an orientation."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.data.orientation import quaternion_groups, quaternion_messages

F64 = torch.float64


def rotation_demos(n=6, T=80, seed=0, flip_every=None, negate=(), positive_w=False):
    """A hand position (3 DoFs), a wrist quaternion (4 DoFs: a rotation about a tilted axis
    by a smooth angle) and a robot joint (1 DoF, following the wrist's angle), per demo;
    ``flip_every``: the export switches to -q on every so many samples; ``negate``: demos
    stored as -q throughout; ``positive_w``: the export's convention of a non-negative
    scalar part (a flip where the angle passes pi, at another time in every demo)."""
    rng = np.random.default_rng(seed)
    trajs = []
    for i in range(n):
        s = np.linspace(0, 1, T)
        amp = 1.0 + 0.2 * rng.normal()
        hand = np.stack([np.sin(np.pi * s), 0.3 * s, 0.1 * np.cos(np.pi * s)], 1)
        ang = 2.5 * amp * s + 0.2                                 # up to ~3 rad: w crosses 0
        axis = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])
        q = np.concatenate([np.cos(ang / 2)[:, None], np.sin(ang / 2)[:, None] * axis], 1)
        if flip_every:
            q[(np.arange(T) // flip_every) % 2 == 1] *= -1
        if i in negate:
            q = -q
        if positive_w:
            q[q[:, 0] < 0] *= -1
        robot = (2.0 * amp * s ** 2)[:, None]
        trajs.append(np.concatenate([hand, q, robot], 1) + 1e-4 * rng.normal(size=(T, 8)))
    names = ["hx", "hy", "hz", "qw", "qx", "qy", "qz", "robot_q1"]
    return tp.Demonstrations(trajs, dof_names=names, observed=list(range(7)))


def test_the_quaternion_is_found_and_nothing_else():
    demos = rotation_demos()
    assert quaternion_groups(demos) == [[3, 4, 5, 6]]
    assert quaternion_messages(demos) == []
    # unit-norm rows that never move (a fixed frame) are no quaternion DoFs
    still = [torch.cat([y[:, :3], torch.tensor([[1.0, 0, 0, 0]], dtype=F64).expand(len(y), 4),
                        y[:, 7:]], 1) for y in demos.trajectories]
    assert quaternion_groups(tp.Demonstrations(still, observed=[0, 1, 2])) == []


def test_flips_and_hemispheres_are_named_and_fit_warns():
    demos = rotation_demos(flip_every=7, negate=(3,))
    msgs = quaternion_messages(demos)
    assert len(msgs) == 1
    assert "['qw', 'qx', 'qy', 'qz']" in msgs[0] and "switch between q and -q" in msgs[0]
    assert "demo 0" in msgs[0] and "sample 7" in msgs[0]
    hemi = quaternion_messages(rotation_demos(negate=(3,)))
    assert len(hemi) == 1 and "other hemisphere" in hemi[0] and "demo 3" in hemi[0]
    with pytest.warns(UserWarning, match="look like a unit quaternion"):
        tp.InteractionProMP(n_components=1, n_basis=8, reg_covar=1e-2).fit(demos)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        quaternion_messages(tp.data.continuous_quaternions(demos))


def test_continuous_quaternions_undo_flips_and_keep_the_orientations():
    clean = rotation_demos()
    raw = rotation_demos(flip_every=7, negate=(3,))
    fixed = tp.data.continuous_quaternions(raw)
    assert quaternion_messages(fixed) == []
    for a, b, c in zip(fixed.trajectories, raw.trajectories, clean.trajectories):
        # the same rotations: q and -q up to sign, sample by sample
        dots = (a[:, 3:7] * b[:, 3:7]).sum(-1).abs()
        torch.testing.assert_close(dots, torch.ones_like(dots), atol=1e-3, rtol=0)
        torch.testing.assert_close(a[:, 3:7], c[:, 3:7], atol=1e-3, rtol=0)   # the clean export
        torch.testing.assert_close(a[:, [0, 1, 2, 7]], b[:, [0, 1, 2, 7]], rtol=0, atol=0)
    assert fixed.dof_names == raw.dof_names and fixed.observed == raw.observed
    # given by name; a count that is not a multiple of 4 is refused
    byname = tp.data.continuous_quaternions(raw, dofs=["qw", "qx", "qy", "qz"])
    torch.testing.assert_close(byname.trajectories[2], fixed.trajectories[2])
    # a test set in the training set's hemisphere
    other = tp.data.continuous_quaternions(rotation_demos(n=2, seed=3, negate=(0, 1)),
                                           reference=raw)
    assert float(other.trajectories[0][0, 3:7] @ fixed.trajectories[0][0, 3:7]) > 0
    alone = tp.data.continuous_quaternions(rotation_demos(n=2, seed=3, negate=(0, 1)))
    assert float(alone.trajectories[0][0, 3:7] @ fixed.trajectories[0][0, 3:7]) < 0
    with pytest.raises(ValueError, match="4 per quaternion"):
        tp.data.continuous_quaternions(raw, dofs=["qw", "qx", "qy"])


def test_continuity_is_what_the_prediction_needs():
    # an export with a non-negative scalar part flips where the wrist turns past pi, at
    # another time in every demo: the robot, which follows the wrist, is predicted worse
    # from it than from continuous quaternions (training and test sets alike)
    raw = rotation_demos(n=10, seed=1, positive_w=True)
    raw_test = rotation_demos(n=4, seed=2, positive_w=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        errs = {}
        for name, train, test in (("raw", raw, raw_test),
                                  ("fixed", tp.data.continuous_quaternions(raw),
                                   tp.data.continuous_quaternions(raw_test, reference=raw))):
            model = tp.InteractionProMP(n_components=1, n_basis=8).fit(train)
            e = []
            for z, y in zip(test.phases(), test.trajectories):
                pred = model.predict(z[:40], y[:40, :7], z)[..., 0]
                e.append(float((pred - y[:, 7]).pow(2).mean().sqrt()))
            errs[name] = math.fsum(e) / len(e)
    assert errs["fixed"] < errs["raw"], errs


def test_continuous_quaternions_refuses_what_is_no_quaternion():
    demos = rotation_demos()
    with pytest.raises(ValueError, match=r"\['hx', 'hy', 'hz', 'qw'\] are not a unit "
                                         r"quaternion: demo 0 sample \d+ .* norm"):
        tp.data.continuous_quaternions(demos, dofs=["hx", "hy", "hz", "qw"])
    with pytest.raises(TypeError, match="demos must be Demonstrations, got list"):
        tp.data.continuous_quaternions(list(demos.trajectories))
    with pytest.raises(TypeError, match="reference must be Demonstrations, got list"):
        tp.data.continuous_quaternions(demos, reference=[])
    # the reference's quaternion is found by name, wherever it is
    other = tp.Demonstrations([y[:, [3, 4, 5, 6, 0]] for y in rotation_demos(negate=(0,))
                               .trajectories], dof_names=["qw", "qx", "qy", "qz", "hx"])
    got = tp.data.continuous_quaternions(rotation_demos(), reference=other)
    assert float(got.trajectories[0][0, 3:7] @ other.trajectories[0][0, :4]) > 0
    short = tp.Demonstrations([y[:, :5] for y in demos.trajectories],
                              dof_names=["hx", "hy", "hz", "qw", "qx"])
    with pytest.raises(ValueError, match=r"reference: has no DoF \['qy', 'qz'\]"):
        tp.data.continuous_quaternions(demos, reference=short)
    # a noisy sensor's quaternion (norm within 10 %) given by name is one
    noisy = tp.Demonstrations([torch.cat([y[:, :3], 1.05 * y[:, 3:7], y[:, 7:]], 1)
                               for y in demos.trajectories], dof_names=demos.dof_names)
    tp.data.continuous_quaternions(noisy, dofs=["qw", "qx", "qy", "qz"])
