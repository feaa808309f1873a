"""Tests for torchpromp.kinematics: bundled URDFs, FK, Jacobians, IK, Cartesian error."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("pytorch_kinematics")

from torchpromp import robotics as K
from torchpromp.robotics import (
    cartesian_error,
    inverse_kinematics,
    inverse_kinematics_trajectory,
    load_robot,
    mean_cartesian_error,
)
from torchpromp.robotics import robot as robot_module
from torchpromp.robotics.robot import ROBOT_NAMES

REPO = Path(__file__).resolve().parents[2]

# Independent description of the two arms, straight from the spec-sheet parameters:
# segment lengths d1 (base->shoulder), d3 (shoulder->elbow), d5 (elbow->wrist),
# d7 (wrist->flange); joint axes in the base frame at q = 0; joint limits in degrees.
SPECS = {
    "kuka_lwr4": {
        "d": (0.3105, 0.400, 0.390, 0.078),
        "axes": ((0, 0, 1), (0, -1, 0), (0, 0, 1), (0, 1, 0), (0, 0, 1), (0, -1, 0), (0, 0, 1)),
        "limits_deg": (170, 120, 170, 120, 170, 120, 170),
        "height": 1.1785,
    },
    "kuka_iiwa14": {
        "d": (0.360, 0.420, 0.400, 0.126),
        "axes": ((0, 0, 1), (0, 1, 0), (0, 0, 1), (0, -1, 0), (0, 0, 1), (0, 1, 0), (0, 0, 1)),
        "limits_deg": (170, 120, 170, 120, 170, 120, 175),
        "height": 1.306,
    },
}


def _rot(axis, angle):
    """Rodrigues: rotations (N, 3, 3) about a fixed unit axis by angles (N,)."""
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * Kx + (1 - c) * (Kx @ Kx)


def numpy_fk(name, q):
    """Reference FK (numpy, float64): flange positions (N, 3) and orientations (N, 3, 3).

    Joint 1 at the base, 2 and 3 at the shoulder (d1 up), 4 and 5 at the elbow (d3 further),
    6 and 7 at the wrist (d5 further), flange d7 beyond the wrist; all along local z.
    """
    spec = SPECS[name]
    d1, d3, d5, d7 = spec["d"]
    q = np.asarray(q, dtype=np.float64)
    N = q.shape[0]
    ez = np.array([0.0, 0.0, 1.0])
    R = np.broadcast_to(np.eye(3), (N, 3, 3)).copy()
    p = np.zeros((N, 3))
    seg_before = {0: 0.0, 1: d1, 2: 0.0, 3: d3, 4: 0.0, 5: d5, 6: 0.0}
    for i in range(7):
        p = p + (R @ ez) * seg_before[i]  # move along the current column to joint i+1
        R = R @ _rot(spec["axes"][i], q[:, i])
    p = p + (R @ ez) * d7
    return p, R


def random_q(name, n, seed):
    lim = np.radians(np.asarray(SPECS[name]["limits_deg"], dtype=np.float64))
    rng = np.random.default_rng(seed)
    return rng.uniform(-lim, lim, size=(n, 7))


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module", params=list(SPECS))
def arm(request):
    return request.param, load_robot(request.param)


# ------------------------------------------------------------------------------ robot models
def test_known_robot_names():
    assert set(ROBOT_NAMES) == {"kuka_lwr4", "kuka_iiwa14"}


def test_robot_attributes(arm):
    name, robot = arm
    assert robot.n_joints == 7
    assert robot.joint_names == [f"{name}_joint_{i}" for i in range(1, 8)]
    assert robot.end_link == f"{name}_flange"
    assert robot.joint_limits.shape == (7, 2)
    assert robot.joint_limits.dtype == torch.float64
    expected = torch.tensor(
        [math.radians(a) for a in SPECS[name]["limits_deg"]], dtype=torch.float64
    )
    torch.testing.assert_close(robot.joint_limits[:, 1], expected, rtol=0, atol=1e-12)
    torch.testing.assert_close(robot.joint_limits[:, 0], -expected, rtol=0, atol=1e-12)
    assert "joint_limits" in dict(robot.named_buffers())


@pytest.mark.parametrize("fname", ["kuka_lwr4.urdf", "kuka_iiwa14.urdf"])
def test_urdfs_live_only_in_the_package(fname):
    packaged = REPO / "torchpromp" / "robotics" / "urdf" / fname
    assert packaged.is_file()
    assert not (REPO / "data" / "robots" / fname).exists()  # no duplicate copy
    assert K.robot_data_dirs()[0] == packaged.parent


def test_load_robot_by_path_and_alias():
    path = REPO / "torchpromp" / "robotics" / "urdf" / "kuka_iiwa14.urdf"
    r = load_robot(str(path))
    assert r.end_link == "kuka_iiwa14_flange"  # the only leaf link
    assert r.urdf_path == path
    torch.testing.assert_close(
        r(torch.zeros(7)), torch.tensor([0.0, 0.0, 1.306], dtype=torch.float64), rtol=0, atol=1e-6
    )
    assert load_robot("lwr4").name == "kuka_lwr4"


def test_intermediate_end_link():
    r = load_robot("kuka_lwr4", end_link="kuka_lwr4_link_4")  # elbow
    assert r.n_joints == 4
    torch.testing.assert_close(
        r(torch.zeros(4)), torch.tensor([0.0, 0.0, 0.7105], dtype=torch.float64), rtol=0, atol=1e-6
    )


# ------------------------------------------------------------------------------ forward kinematics
def test_fk_matches_independent_numpy_reference(arm):
    name, robot = arm
    q = random_q(name, 1000, seed=0)
    p_ref, R_ref = numpy_fk(name, q)
    T = robot.forward_kinematics(torch.from_numpy(q)).numpy()
    p = robot(torch.from_numpy(q)).numpy()
    assert p.shape == (1000, 3) and T.shape == (1000, 4, 4)
    assert np.abs(p - p_ref).max() <= 1e-6
    assert np.abs(T[:, :3, 3] - p_ref).max() <= 1e-6
    assert np.abs(T[:, :3, :3] - R_ref).max() <= 1e-6
    np.testing.assert_allclose(T[:, 3], np.broadcast_to([0, 0, 0, 1], (1000, 4)), atol=1e-12)
    # the sample really spans the workspace (a constant FK would not pass the above anyway)
    assert p_ref.std(axis=0).min() > 0.1


def test_chunked_fk_equals_one_call_bit_for_bit(monkeypatch):
    arm = K.load_robot("kuka_lwr4")
    q = arm.sample_configurations(1000, torch.Generator().manual_seed(0)).reshape(10, 100, -1)
    q.requires_grad_(True)
    one = arm.forward_kinematics(q)
    monkeypatch.setattr(robot_module, "FK_CHUNK", 64)
    chunked = arm.forward_kinematics(q)
    assert torch.equal(chunked, one)
    g1, = torch.autograd.grad(one[..., :3, 3].sum(), q)
    g2, = torch.autograd.grad(chunked[..., :3, 3].sum(), q)
    assert torch.equal(g1, g2)


def test_fk_at_zero_points_straight_up(arm):
    name, robot = arm
    p = robot(torch.zeros(7, dtype=torch.float64))
    assert p.shape == (3,)
    assert abs(p[0].item()) <= 1e-9 and abs(p[1].item()) <= 1e-9
    assert abs(p[2].item() - SPECS[name]["height"]) <= 1e-6
    assert SPECS["kuka_lwr4"]["height"] == pytest.approx(0.3105 + 0.4 + 0.39 + 0.078)


def test_position_jacobian_matches_central_differences(arm):
    name, robot = arm
    q = torch.from_numpy(random_q(name, 25, seed=1))
    J = robot.jacobian(q)
    Jp = robot.position_jacobian(q)
    assert J.shape == (25, 6, 7) and Jp.shape == (25, 3, 7)
    torch.testing.assert_close(Jp, J[:, :3])
    h = 1e-6
    fd = torch.empty_like(Jp)
    for j in range(7):
        dq = torch.zeros(7, dtype=torch.float64)
        dq[j] = h
        fd[:, :, j] = (robot(q + dq) - robot(q - dq)) / (2 * h)
    assert (Jp - fd).abs().max().item() <= 1e-5
    # joint 7 turns about the flange axis: it cannot move the flange position
    assert Jp[:, :, 6].abs().max().item() <= 1e-9
    # autograd through forward() agrees with the Jacobian
    qg = q.clone().requires_grad_(True)
    w = torch.tensor([0.3, -1.0, 2.0], dtype=torch.float64)
    (robot(qg) @ w).sum().backward()
    torch.testing.assert_close(qg.grad, torch.einsum("bij,i->bj", Jp, w), rtol=0, atol=1e-9)


def test_batch_shapes(arm):
    name, robot = arm
    q = torch.from_numpy(random_q(name, 4 * 5, seed=2)).reshape(4, 5, 7)
    p = robot(q)
    assert p.shape == (4, 5, 3)
    assert robot.forward_kinematics(q).shape == (4, 5, 4, 4)
    assert robot.jacobian(q).shape == (4, 5, 6, 7)
    assert robot.position_jacobian(q).shape == (4, 5, 3, 7)
    torch.testing.assert_close(p.reshape(20, 3), robot(q.reshape(20, 7)))
    torch.testing.assert_close(p[2, 3], robot(q[2, 3]))
    assert robot(torch.zeros(0, 3, 7)).shape == (0, 3, 3)
    # array-likes are accepted and cast to the module's dtype
    assert robot(np.zeros((2, 7))).dtype == torch.float64
    assert robot(torch.zeros(2, 7, dtype=torch.float32)).dtype == torch.float64


def test_to_float32_moves_the_chain(arm):
    name, _ = arm
    robot = load_robot(name)
    q = torch.from_numpy(random_q(name, 200, seed=3))
    p64 = robot(q)
    r32 = robot.to(torch.float32)
    assert r32 is robot
    assert robot.dtype == torch.float32 and robot.joint_limits.dtype == torch.float32
    assert robot.chain.dtype == torch.float32
    p32 = robot(q.float())
    assert p32.dtype == torch.float32
    assert (p32.double() - p64).abs().max().item() <= 1e-5
    assert robot.jacobian(q.float()).dtype == torch.float32
    robot.double()
    assert robot.chain.dtype == torch.float64
    torch.testing.assert_close(robot(q), p64, rtol=0, atol=1e-12)


# ------------------------------------------------------------------------------ inverse kinematics
def test_ik_reaches_random_reachable_targets(arm):
    name, robot = arm
    q_true = torch.from_numpy(random_q(name, 300, seed=4))
    targets = robot(q_true)
    q, err = inverse_kinematics(robot, targets)
    assert q.shape == (300, 7) and err.shape == (300,)
    assert err.max().item() < 1e-4
    torch.testing.assert_close(err, torch.linalg.vector_norm(robot(q) - targets, dim=-1))
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    assert bool(((q >= lo) & (q <= hi)).all())
    assert bool(robot.within_limits(q).all())


def test_ik_batched_leading_dims_and_q0():
    robot = load_robot("kuka_lwr4")
    q_true = torch.from_numpy(random_q("kuka_lwr4", 6, seed=5)).reshape(2, 3, 7)
    targets = robot(q_true)
    # starting at the solution: nothing to do
    q, err = inverse_kinematics(robot, targets, q0=q_true)
    assert q.shape == (2, 3, 7) and err.shape == (2, 3)
    torch.testing.assert_close(q, q_true)
    q, err = inverse_kinematics(robot, targets, q0=robot.default_posture())
    assert err.max().item() < 1e-4
    # a single target, unbatched
    q1, e1 = inverse_kinematics(robot, targets[0, 0])
    assert q1.shape == (7,) and e1.shape == ()
    assert e1.item() < 1e-4


def test_ik_unreachable_target_reports_error():
    robot = load_robot("kuka_lwr4")
    far = torch.tensor([3.0, 0.0, 0.5], dtype=torch.float64)  # 3 m away: out of reach
    q, err = inverse_kinematics(robot, far, max_iter=100)
    assert err.item() > 1.5
    assert bool(robot.within_limits(q))


def test_ik_respect_limits_clamps():
    robot = load_robot("kuka_lwr4")
    q0 = torch.full((7,), 3.5, dtype=torch.float64)  # outside every limit
    q, _ = inverse_kinematics(robot, robot(robot.default_posture()), q0=q0, max_iter=5)
    assert bool(robot.within_limits(q))
    q_free, _ = inverse_kinematics(robot, robot(q0), q0=q0, max_iter=5, respect_limits=False)
    torch.testing.assert_close(q_free, q0)  # already at the target, not clamped


def test_ik_trajectory_is_smooth(arm):
    _name, robot = arm
    T = 60
    s = torch.linspace(0.0, 1.0, T, dtype=torch.float64)
    centre = torch.tensor([0.45, 0.0, 0.65], dtype=torch.float64)
    circle = centre + torch.stack(
        [0.12 * torch.cos(2 * math.pi * s), 0.12 * torch.sin(2 * math.pi * s), 0.1 * s], dim=-1
    )
    paths = torch.stack([circle, circle + torch.tensor([0.0, 0.1, -0.1], dtype=torch.float64)])
    q, err = inverse_kinematics_trajectory(robot, paths)
    assert q.shape == (2, T, 7) and err.shape == (2, T)
    assert err.max().item() < 1e-4
    torch.testing.assert_close(robot(q), paths, rtol=0, atol=1e-4)
    cart_step = torch.linalg.vector_norm(paths[:, 1:] - paths[:, :-1], dim=-1).max().item()
    joint_step = (q[:, 1:] - q[:, :-1]).abs().max().item()
    assert cart_step < 0.015
    assert joint_step < 0.1  # ~1.3 cm way-point spacing -> no joint jumps
    assert bool(robot.within_limits(q).all())
    # unbatched (T, 3) input
    q1, e1 = inverse_kinematics_trajectory(robot, circle)
    assert q1.shape == (T, 7) and e1.shape == (T,)
    torch.testing.assert_close(q1, q[0])


# ------------------------------------------------------------------------------ Cartesian error
def test_cartesian_error_values_and_broadcasting():
    p = torch.tensor([[0.0, 0.0, 0.0], [1.0, 2.0, 2.0]], dtype=torch.float64)
    ref = torch.zeros(3, dtype=torch.float64)
    torch.testing.assert_close(
        cartesian_error(p, ref), torch.tensor([0.0, 3.0], dtype=torch.float64)
    )
    a = torch.randn(5, 1, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    b = torch.randn(4, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    e = cartesian_error(a, b)
    assert e.shape == (5, 4)
    torch.testing.assert_close(e[2, 3], torch.linalg.vector_norm(a[2, 0] - b[3]))
    assert cartesian_error([0.0, 0.0, 0.0], [0.0, 3.0, 4.0]).item() == pytest.approx(5.0)


def test_mean_cartesian_error_averages_over_time():
    g = torch.Generator().manual_seed(2)
    p = torch.randn(3, 10, 3, generator=g, dtype=torch.float64)
    ref = torch.randn(3, 10, 3, generator=g, dtype=torch.float64)
    m = mean_cartesian_error(p, ref)
    assert m.shape == (3,)
    torch.testing.assert_close(m, torch.linalg.vector_norm(p - ref, dim=-1).mean(dim=1))
    torch.testing.assert_close(
        mean_cartesian_error(p, ref, dim=0), torch.linalg.vector_norm(p - ref, dim=-1).mean(dim=0)
    )
    torch.testing.assert_close(
        mean_cartesian_error(p, ref, dim=(0, 1)), torch.linalg.vector_norm(p - ref, dim=-1).mean()
    )
    with pytest.raises(ValueError, match="coordinate axis"):
        mean_cartesian_error(p, ref, dim=-1)
    with pytest.raises(ValueError, match="out of range"):
        mean_cartesian_error(p, ref, dim=5)


# ------------------------------------------------------------------------------ bad input
def test_missing_urdf_names_path_and_known_robots(tmp_path):
    missing = tmp_path / "no_such_robot.urdf"
    with pytest.raises(FileNotFoundError) as info:
        load_robot(missing)
    msg = str(info.value)
    assert str(missing) in msg
    assert "kuka_lwr4" in msg and "kuka_iiwa14" in msg
    with pytest.raises(FileNotFoundError, match="ur5"):
        load_robot("ur5")


def test_wrong_end_link_lists_available_links():
    with pytest.raises(ValueError) as info:
        load_robot("kuka_lwr4", end_link="kuka_lwr4_hand")
    msg = str(info.value)
    assert "kuka_lwr4_hand" in msg
    for link in ["kuka_lwr4_link_0", "kuka_lwr4_link_7", "kuka_lwr4_flange"]:
        assert link in msg


def test_ambiguous_default_end_link(tmp_path):
    urdf = """<robot name="fork">
      <link name="base"/><link name="a"/><link name="b"/>
      <joint name="ja" type="revolute"><parent link="base"/><child link="a"/>
        <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
      <joint name="jb" type="revolute"><parent link="base"/><child link="b"/>
        <origin xyz="0 0 0.5"/><axis xyz="0 1 0"/>
        <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
    </robot>"""
    path = tmp_path / "fork.urdf"
    path.write_text(urdf)
    with pytest.raises(ValueError, match="leaf links"):
        load_robot(path)
    r = load_robot(path, end_link="b")
    assert r.n_joints == 1 and r.joint_names == ["jb"]
    torch.testing.assert_close(
        r(torch.zeros(1)), torch.tensor([0.0, 0.0, 0.5], dtype=torch.float64), rtol=0, atol=1e-7
    )


def test_wrong_number_of_joints(arm):
    _, robot = arm
    with pytest.raises(ValueError, match="expected 7 joint values in the last dimension, got 6"):
        robot(torch.zeros(6))
    with pytest.raises(ValueError, match="expected 7 joint values in the last dimension, got 8"):
        robot.jacobian(torch.zeros(2, 3, 8))
    with pytest.raises(ValueError, match="expected 7 joint values"):
        inverse_kinematics(robot, torch.zeros(3), q0=torch.zeros(6))


def test_points_need_three_coordinates():
    with pytest.raises(ValueError, match="expected 3 coordinates"):
        cartesian_error(torch.zeros(4, 2), torch.zeros(4, 2))
    with pytest.raises(ValueError, match="expected 3 coordinates"):
        cartesian_error(torch.zeros(4, 3), torch.zeros(4, 2))
    with pytest.raises(ValueError, match="expected 3 coordinates"):
        inverse_kinematics(load_robot("kuka_lwr4"), torch.zeros(5, 2))


def test_kinematics_module_is_a_re_export():
    import torchpromp as tp
    from torchpromp.robotics import errors, inverse, kinematics, robot

    assert tp.kinematics is kinematics
    assert kinematics.load_robot is robot.load_robot and kinematics.Robot is robot.Robot
    assert kinematics.inverse_kinematics is inverse.inverse_kinematics
    assert kinematics.cartesian_error is errors.cartesian_error
    assert set(K.__all__) <= set(kinematics.__all__)


def test_robotics_uses_no_private_pytorch_kinematics_names():
    src = "".join((REPO / "torchpromp" / "robotics" / f).read_text()
                  for f in ("robot.py", "inverse.py", "errors.py"))
    assert "._root" not in src and "robot._" not in src


def test_position_and_jacobian_is_public_and_consistent(arm):
    _, arm = arm
    q = arm.sample_configurations(4, generator=torch.Generator().manual_seed(1), margin=0.1)
    p, J = arm.position_and_jacobian(q)
    torch.testing.assert_close(p, arm(q))
    torch.testing.assert_close(J, arm.position_jacobian(q))
    with pytest.raises(ValueError, match="expected shape"):
        arm.position_and_jacobian(q[None])
