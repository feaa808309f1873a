"""Robot models, forward kinematics and position inverse kinematics.

A thin, batched, dtype/device-aware wrapper around a `pytorch_kinematics
<https://github.com/UM-ARM-Lab/pytorch_kinematics>`_ serial chain, plus the Cartesian error
measure of the paper (Maeda et al. 2017, eq. 23: Euclidean distance between end-effector
positions, averaged over time).

Two arms ship with the package (kinematic models only, ``torchpromp/robotics/urdf``):

* ``"kuka_lwr4"``   -- KUKA LWR 4+, flange at (0, 0, 1.1785) m for q = 0;
* ``"kuka_iiwa14"`` -- KUKA LBR iiwa 14 R820, flange at (0, 0, 1.306) m for q = 0.

Shapes: ``n`` = number of joints (7 for both arms); ``...`` = any leading (batch, time) dims.
All angles are in radians, all lengths in metres.

``pytorch_kinematics`` is an optional dependency (``pip install torchpromp[kinematics]``);
it is imported lazily, so ``import torchpromp`` works without it.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import torch

__all__ = [
    "ROBOT_NAMES",
    "Robot",
    "cartesian_error",
    "inverse_kinematics",
    "inverse_kinematics_trajectory",
    "load_robot",
    "mean_cartesian_error",
]

# name -> (URDF file name, default end link)
_ROBOTS = {
    "kuka_lwr4": ("kuka_lwr4.urdf", "kuka_lwr4_flange"),
    "kuka_iiwa14": ("kuka_iiwa14.urdf", "kuka_iiwa14_flange"),
}
_ALIASES = {
    "lwr4": "kuka_lwr4",
    "lwr": "kuka_lwr4",
    "kuka_lwr": "kuka_lwr4",
    "kuka_lwr4+": "kuka_lwr4",
    "iiwa14": "kuka_iiwa14",
    "iiwa": "kuka_iiwa14",
    "kuka_iiwa": "kuka_iiwa14",
}
#: Names accepted by :func:`load_robot` (besides a path to a URDF file).
ROBOT_NAMES: tuple[str, ...] = tuple(_ROBOTS)

# A bent, non-singular posture (elbow and wrist flexed) used as the default IK start for
# 7-joint arms; signs are irrelevant for singularity, the joints 2/4/6 just must not be 0.
_DEFAULT_POSTURE_7 = (0.0, 0.5, 0.0, -1.2, 0.0, 0.6, 0.0)


def _import_pk():
    try:
        import pytorch_kinematics as pk
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError(
            "torchpromp.kinematics needs the optional dependency 'pytorch-kinematics' "
            "(pip install 'torchpromp[kinematics]' or pip install pytorch-kinematics)"
        ) from err
    return pk


def robot_data_dirs() -> list[Path]:
    """Folders searched for the bundled URDFs, in order: the package's own
    ``torchpromp/robotics/urdf``."""
    here = Path(__file__).resolve().parent
    return [here / "urdf"]


def _known_names_text() -> str:
    return ", ".join(repr(n) for n in ROBOT_NAMES)


def _resolve_urdf(name_or_path) -> tuple[Path, str | None, str]:
    """Return (URDF path, default end link or None, robot name)."""
    if isinstance(name_or_path, (str, os.PathLike)):
        key = os.fspath(name_or_path)
    else:
        raise TypeError(
            f"load_robot: expected a robot name ({_known_names_text()}) or a URDF path, "
            f"got {type(name_or_path).__name__}"
        )
    canon = _ALIASES.get(key.lower(), key.lower())
    if canon in _ROBOTS:
        fname, end_link = _ROBOTS[canon]
        tried = [d / fname for d in robot_data_dirs()]
        for p in tried:
            if p.is_file():
                return p, end_link, canon
        raise FileNotFoundError(
            f"URDF for robot {canon!r} not found; looked at: "
            + ", ".join(f"'{p}'" for p in tried)
            + f". Known robot names: {_known_names_text()}"
        )
    p = Path(key).expanduser()
    if not p.is_file():
        raise FileNotFoundError(
            f"URDF file not found: '{p}' (and {key!r} is not a known robot name). "
            f"Known robot names: {_known_names_text()}; or pass the path to an existing "
            f".urdf file"
        )
    return p, None, p.stem


class Robot(torch.nn.Module):
    """A serial-chain robot arm: batched forward kinematics and Jacobians.

    Wraps a ``pytorch_kinematics.SerialChain`` from the URDF's root link to ``end_link``.
    The module has no parameters; its dtype/device are those of the ``joint_limits`` buffer,
    and ``robot.to(torch.float32)``, ``robot.to("cuda")``, ``robot.double()`` ... move the
    kinematic chain as well. Inputs are cast to the module's dtype and device.

    Prefer :func:`load_robot` to build one.

    Args:
        urdf: URDF text (``str`` or ``bytes``).
        end_link: name of the end-effector link (e.g. ``"kuka_lwr4_flange"``).
        name: a label for ``repr`` (e.g. ``"kuka_lwr4"``).
        dtype, device: where the chain lives (default float64 on the CPU).

    Attributes:
        name (str): the robot's label.
        end_link (str): the end-effector link.
        joint_names (list[str]): the ``n_joints`` movable joints, base to tip; the order
            of the last dimension of every ``q``.
        n_joints (int): number of movable joints ``n``.
        link_names (list[str]): all links of the URDF (valid ``end_link`` values).
        joint_limits (Tensor ``(n, 2)``): lower / upper limits in radians (buffer).
        urdf_path (Path | None): where the URDF came from, if a file.
    """

    def __init__(
        self,
        urdf: str | bytes,
        end_link: str,
        name: str = "robot",
        dtype: torch.dtype = torch.float64,
        device: str | torch.device = "cpu",
        urdf_path: str | os.PathLike | None = None,
    ):
        super().__init__()
        pk = _import_pk()
        self.name = str(name)
        self.urdf_path = Path(urdf_path) if urdf_path is not None else None
        where = f" in '{self.urdf_path}'" if self.urdf_path is not None else ""
        full = pk.build_chain_from_urdf(urdf)
        self.link_names = list(full.get_frame_names(exclude_fixed=False))
        if end_link not in self.link_names:
            raise ValueError(
                f"end_link {end_link!r} is not a link{where}; available links: {self.link_names}"
            )
        # NB: pytorch_kinematics' URDF parser builds every offset in float32 whatever the
        # requested dtype, so the chain is built first and then moved to dtype/device.
        chain = pk.build_serial_chain_from_urdf(urdf, end_link)
        self.end_link = str(end_link)
        self.joint_names = list(chain.get_joint_parameter_names())
        self.n_joints = len(self.joint_names)
        if self.n_joints == 0:
            raise ValueError(
                f"end_link {end_link!r}{where} has no movable joint between it and the root link"
            )
        low, high = chain.get_joint_limits()
        limits = torch.tensor([list(low), list(high)], dtype=torch.float64).T.contiguous()
        self.register_buffer("joint_limits", limits.to(dtype=dtype, device=device))
        self.chain = chain
        self._sync_chain()

    # ----------------------------------------------------------------- dtype / device
    def _sync_chain(self) -> None:
        lim = self.joint_limits
        if self.chain.dtype != lim.dtype or torch.device(self.chain.device) != lim.device:
            self.chain = self.chain.to(dtype=lim.dtype, device=lim.device)

    def _apply(self, fn, *args, **kwargs):
        out = super()._apply(fn, *args, **kwargs)
        self._sync_chain()
        return out

    @property
    def dtype(self) -> torch.dtype:
        """The floating dtype of the chain and of every output."""
        return self.joint_limits.dtype

    @property
    def device(self) -> torch.device:
        """The device of the chain and of every output."""
        return self.joint_limits.device

    def extra_repr(self) -> str:
        return (
            f"name={self.name!r}, n_joints={self.n_joints}, end_link={self.end_link!r}, "
            f"dtype={self.dtype}, device={self.device}"
        )

    # ----------------------------------------------------------------- helpers
    def _as_q(self, q, what: str = "q") -> torch.Tensor:
        q = torch.as_tensor(q, dtype=self.dtype, device=self.device)
        if q.ndim == 0 or q.shape[-1] != self.n_joints:
            got = "a scalar" if q.ndim == 0 else f"{q.shape[-1]} (shape {tuple(q.shape)})"
            raise ValueError(
                f"{what}: expected {self.n_joints} joint values in the last dimension, got {got}"
            )
        return q

    def default_posture(self) -> torch.Tensor:
        """A bent, non-singular joint configuration ``(n,)`` inside the limits:
        ``[0, 0.5, 0, -1.2, 0, 0.6, 0]`` rad for 7-joint arms, else the limits' mid-points."""
        lo, hi = self.joint_limits.unbind(-1)
        if self.n_joints == 7:
            q = torch.tensor(_DEFAULT_POSTURE_7, dtype=self.dtype, device=self.device)
        else:
            mid = 0.5 * (lo + hi)
            q = torch.where(torch.isfinite(mid), mid, torch.zeros_like(mid))
        return torch.minimum(torch.maximum(q, lo), hi)

    def clamp(self, q) -> torch.Tensor:
        """Clamp ``q`` ``(..., n)`` to the joint limits; returns ``(..., n)``."""
        q = self._as_q(q)
        lo, hi = self.joint_limits.unbind(-1)
        return torch.minimum(torch.maximum(q, lo), hi)

    def within_limits(self, q, atol: float = 0.0) -> torch.Tensor:
        """Boolean ``(...,)``: whether every joint of ``q`` ``(..., n)`` is within its limits
        (widened by ``atol``)."""
        q = self._as_q(q)
        lo, hi = self.joint_limits.unbind(-1)
        return ((q >= lo - atol) & (q <= hi + atol)).all(dim=-1)

    def sample_configurations(
        self, n: int, generator: torch.Generator | None = None, margin: float = 0.0
    ) -> torch.Tensor:
        """``n`` joint configurations ``(n, n_joints)`` drawn uniformly within the limits
        shrunk by ``margin`` rad on each side (on the CPU generator, then moved)."""
        lo, hi = self.joint_limits.detach().cpu().double().unbind(-1)
        lo, hi = lo + margin, hi - margin
        if not bool(torch.isfinite(lo).all() and torch.isfinite(hi).all()):
            raise ValueError("sample_configurations: every joint needs finite limits")
        u = torch.rand(int(n), self.n_joints, generator=generator, dtype=torch.float64)
        return (lo + u * (hi - lo)).to(dtype=self.dtype, device=self.device)

    # ----------------------------------------------------------------- kinematics
    def forward_kinematics(self, q) -> torch.Tensor:
        """End-effector poses.

        Args:
            q: joint values ``(..., n)`` (any leading dims, e.g. ``(B, T, n)``).

        Returns:
            homogeneous transforms base -> ``end_link``, ``(..., 4, 4)``. Differentiable
            with respect to ``q``.
        """
        q = self._as_q(q)
        lead = q.shape[:-1]
        flat = q.reshape(-1, self.n_joints)
        if flat.shape[0] == 0:
            return q.new_zeros(*lead, 4, 4)
        m = self.chain.forward_kinematics(flat).get_matrix()
        return m.reshape(*lead, 4, 4)

    def forward(self, q) -> torch.Tensor:
        """End-effector positions.

        Args:
            q: joint values ``(..., n)`` (any leading dims, e.g. ``(B, T, n)``).

        Returns:
            positions of ``end_link`` in the base frame, ``(..., 3)``, in metres.
        """
        return self.forward_kinematics(q)[..., :3, 3]

    def jacobian(self, q) -> torch.Tensor:
        """Geometric Jacobian of ``end_link`` in the base frame.

        Args:
            q: joint values ``(..., n)``.

        Returns:
            ``(..., 6, n)``: rows 0-2 the linear velocity (d position / dq), rows 3-5 the
            angular velocity, as returned by ``pytorch_kinematics``' ``chain.jacobian``.
        """
        q = self._as_q(q)
        lead = q.shape[:-1]
        flat = q.reshape(-1, self.n_joints)
        if flat.shape[0] == 0:
            return q.new_zeros(*lead, 6, self.n_joints)
        return self.chain.jacobian(flat).reshape(*lead, 6, self.n_joints)

    def position_jacobian(self, q) -> torch.Tensor:
        """d(end-effector position)/dq, ``(..., 3, n)`` for ``q`` ``(..., n)``."""
        return self.jacobian(q)[..., :3, :]

    def _position_and_jacobian(self, flat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """For ``flat`` ``(B, n)``: positions ``(B, 3)`` and position Jacobians ``(B, 3, n)``
        from a single FK pass."""
        J, T = self.chain.jacobian(flat, ret_eef_pose=True)
        return T[:, :3, 3], J[:, :3, :]


def load_robot(
    name_or_path: str | os.PathLike = "kuka_lwr4",
    end_link: str | None = None,
    dtype: torch.dtype = torch.float64,
    device: str | torch.device = "cpu",
) -> Robot:
    """Load a bundled robot by name, or any serial-chain URDF by path.

    Args:
        name_or_path: ``"kuka_lwr4"`` (KUKA LWR 4+), ``"kuka_iiwa14"`` (KUKA LBR iiwa 14
            R820) -- see :data:`ROBOT_NAMES`; aliases ``"lwr4"``, ``"iiwa14"`` -- or a path
            to a ``.urdf`` file.
        end_link: the end-effector link. Default: the flange (``"<name>_flange"``) for the
            bundled robots; for another URDF, its only leaf link (``ValueError`` if the URDF
            has several leaves -- then name one).
        dtype, device: of the returned module (default float64 on the CPU).

    Returns:
        a :class:`Robot`.

    Raises:
        FileNotFoundError: the URDF does not exist (the message names the path and the
            known robot names).
        ValueError: ``end_link`` is not a link of the URDF (the message lists the links).
    """
    path, default_end, name = _resolve_urdf(name_or_path)
    data = path.read_bytes()
    if end_link is None:
        end_link = default_end
    if end_link is None:
        pk = _import_pk()
        full = pk.build_chain_from_urdf(data)
        leaves = _leaf_links(full)
        if len(leaves) != 1:
            raise ValueError(
                f"'{path}' has {len(leaves)} leaf links {leaves}; pass end_link= "
                f"(available links: {list(full.get_frame_names(exclude_fixed=False))})"
            )
        end_link = leaves[0]
    return Robot(data, end_link, name=name, dtype=dtype, device=device, urdf_path=path)


def _leaf_links(chain) -> list[str]:
    out = []
    stack = [chain._root]
    while stack:
        f = stack.pop()
        if not f.children:
            out.append(f.name.strip("\n"))
        stack.extend(reversed(f.children))
    return out


# ===================================================================== inverse kinematics
def inverse_kinematics(
    robot: Robot,
    targets,
    q0=None,
    max_iter: int = 200,
    damping: float = 1e-2,
    tol: float = 1e-5,
    respect_limits: bool = True,
    max_step: float = 0.3,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Batched position-only inverse kinematics by damped least squares (Levenberg-Marquardt).

    Each iteration, for every not-yet-converged target, takes the step
    ``dq = J^T (J J^T + damping^2 I)^-1 (p* - p(q))`` with ``J`` the ``(3, n)`` position
    Jacobian, scales it down so that no joint moves more than ``max_step`` rad, and (with
    ``respect_limits``) clamps ``q`` to the joint limits. Targets whose error is below
    ``tol`` are frozen; iteration stops when all are. A joint sitting at a limit that the
    step would push further out is dropped from that step's Jacobian (a simple active set),
    which keeps the solver from stalling next to the limits. Fully vectorised over the batch.
    Orientation is left free (the arm's redundancy is resolved by the minimum-norm step, so
    the solution stays close to ``q0``).

    Args:
        robot: a :class:`Robot`.
        targets: end-effector positions ``(..., 3)`` in the base frame, metres.
        q0: start configurations ``(..., n)`` (broadcast against ``targets``' leading dims),
            or ``None`` for ``robot.default_posture()`` (a bent, non-singular posture).
        max_iter: maximum number of iterations.
        damping: the damping factor ``lambda`` (``lambda^2`` is added to ``J J^T``).
        tol: position error (m) under which a target counts as reached.
        respect_limits: clamp to the joint limits after every step.
        max_step: largest change of any joint per iteration (rad).

    Returns:
        ``(q, err)``: joint values ``(..., n)`` and the residual position error ``(...,)``
        in metres (``||p(q) - target||``), in the robot's dtype and device.
    """
    tgt = _as_points(targets, robot, "targets")
    n = robot.n_joints
    if q0 is None:
        q0 = robot.default_posture()
    q0 = robot._as_q(q0, "q0")
    lead = torch.broadcast_shapes(tgt.shape[:-1], q0.shape[:-1])
    tgt = tgt.expand(*lead, 3).reshape(-1, 3)
    q = q0.expand(*lead, n).reshape(-1, n).clone()
    lo, hi = robot.joint_limits.unbind(-1)
    if respect_limits:
        q = torch.minimum(torch.maximum(q, lo), hi)
    if q.shape[0] == 0:
        return q.reshape(*lead, n), q.new_zeros(lead)

    eye = torch.eye(3, dtype=q.dtype, device=q.device)
    lam2 = float(damping) ** 2
    with torch.no_grad():
        for _ in range(int(max_iter)):
            p, J = robot._position_and_jacobian(q)
            e = tgt - p
            active = torch.linalg.vector_norm(e, dim=-1) >= tol
            if not bool(active.any()):
                break
            dq = _dls_step(J, e, lam2, eye)
            if respect_limits:
                # Active set: a joint at a limit that the step would push further out is
                # taken out of the Jacobian and the step recomputed -- without this, the
                # clamp eats the step and DLS stalls next to the limits.
                blocked = ((q <= lo) & (dq < 0)) | ((q >= hi) & (dq > 0))
                if bool(blocked.any()):
                    dq = _dls_step(J * (~blocked).unsqueeze(-2).to(J.dtype), e, lam2, eye)
            big = dq.abs().amax(dim=-1, keepdim=True)
            dq = dq * torch.clamp(max_step / big.clamp_min(torch.finfo(big.dtype).tiny), max=1.0)
            dq = torch.where(active.unsqueeze(-1), dq, torch.zeros_like(dq))
            q = q + dq
            if respect_limits:
                q = torch.minimum(torch.maximum(q, lo), hi)
        err = torch.linalg.vector_norm(robot(q) - tgt, dim=-1)
    return q.reshape(*lead, n), err.reshape(lead)


def _dls_step(J: torch.Tensor, e: torch.Tensor, lam2: float, eye: torch.Tensor) -> torch.Tensor:
    """Damped least-squares step ``J^T (J J^T + lam2 I)^-1 e``: J ``(B, 3, n)``, e ``(B, 3)``
    -> ``(B, n)``."""
    A = J @ J.transpose(-1, -2) + lam2 * eye
    return (J.transpose(-1, -2) @ torch.linalg.solve(A, e.unsqueeze(-1))).squeeze(-1)


def inverse_kinematics_trajectory(
    robot: Robot,
    targets,
    q0=None,
    max_iter: int = 200,
    damping: float = 1e-2,
    tol: float = 1e-5,
    respect_limits: bool = True,
    max_step: float = 0.3,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Joint trajectories through Cartesian way-points, warm-starting each point.

    Point ``t`` is solved by :func:`inverse_kinematics` starting from the solution of point
    ``t - 1`` (point 0 from ``q0``), so a smooth Cartesian path gives a smooth joint path.
    Loops over time, vectorised over the batch.

    Args:
        robot: a :class:`Robot`.
        targets: way-points ``(T, 3)`` or ``(..., T, 3)`` (e.g. ``(B, T, 3)``).
        q0: start configuration for the first way-point ``(n,)`` or ``(..., n)``, or ``None``
            for ``robot.default_posture()``.
        max_iter, damping, tol, respect_limits, max_step: as for :func:`inverse_kinematics`.

    Returns:
        ``(q, err)``: joint trajectories ``(..., T, n)`` and position errors ``(..., T)``.
    """
    tgt = _as_points(targets, robot, "targets")
    if tgt.ndim < 2:
        raise ValueError(f"targets: expected shape (T, 3) or (..., T, 3), got {tuple(tgt.shape)}")
    n = robot.n_joints
    lead, T = tgt.shape[:-2], tgt.shape[-2]
    q_prev = robot.default_posture() if q0 is None else robot._as_q(q0, "q0")
    q_prev = q_prev.expand(*lead, n)
    qs, errs = [], []
    for t in range(T):
        q_prev, e = inverse_kinematics(
            robot,
            tgt[..., t, :],
            q0=q_prev,
            max_iter=max_iter,
            damping=damping,
            tol=tol,
            respect_limits=respect_limits,
            max_step=max_step,
        )
        qs.append(q_prev)
        errs.append(e)
    if T == 0:
        return tgt.new_zeros(*lead, 0, n), tgt.new_zeros(*lead, 0)
    return torch.stack(qs, dim=-2), torch.stack(errs, dim=-1)


def _as_points(x, robot: Robot | None, what: str) -> torch.Tensor:
    if robot is not None:
        x = torch.as_tensor(x, dtype=robot.dtype, device=robot.device)
    elif not isinstance(x, torch.Tensor):
        x = torch.as_tensor(x)
        if not x.is_floating_point():
            x = x.to(torch.float64)
    if x.ndim == 0 or x.shape[-1] != 3:
        got = "a scalar" if x.ndim == 0 else f"{x.shape[-1]} (shape {tuple(x.shape)})"
        raise ValueError(
            f"{what}: expected 3 coordinates (x, y, z) in the last dimension, got {got}"
        )
    return x


# ===================================================================== error measures
def cartesian_error(p, p_ref) -> torch.Tensor:
    """Euclidean distance between end-effector positions (eq. 23 of Maeda et al. 2017,
    point-wise).

    Args:
        p: positions ``(..., 3)``.
        p_ref: reference positions ``(..., 3)``; broadcast against ``p``.

    Returns:
        ``||p - p_ref||`` ``(...,)`` (broadcast leading shape), in the units of the input.
    """
    p = _as_points(p, None, "p")
    p_ref = _as_points(p_ref, None, "p_ref")
    if p.dtype != p_ref.dtype:
        dt = torch.promote_types(p.dtype, p_ref.dtype)
        p, p_ref = p.to(dt), p_ref.to(dt)
    return torch.linalg.vector_norm(p - p_ref.to(p.device), dim=-1)


def mean_cartesian_error(p, p_ref, dim: int | Sequence[int] = -2) -> torch.Tensor:
    """Time-averaged Cartesian error (eq. 23 of Maeda et al. 2017).

    Args:
        p: positions, e.g. a trajectory ``(..., T, 3)``.
        p_ref: reference positions broadcastable against ``p``.
        dim: the axis (or axes) of the broadcast ``(..., T, 3)`` input to average over;
            default ``-2``, the time axis. The coordinate axis (``-1``) is not allowed.

    Returns:
        the mean of :func:`cartesian_error` over ``dim``; e.g. ``(...,)`` for ``(..., T, 3)``.
    """
    d = cartesian_error(p, p_ref)
    ndim_in = d.ndim + 1
    dims = [dim] if isinstance(dim, int) else list(dim)
    out_dims = []
    for k in dims:
        k = int(k)
        if not -ndim_in <= k < ndim_in:
            raise ValueError(f"mean_cartesian_error: dim {k} out of range for {ndim_in}-D input")
        k %= ndim_in
        if k == ndim_in - 1:
            raise ValueError("mean_cartesian_error: cannot average over the coordinate axis (-1)")
        out_dims.append(k)
    return d.mean(dim=tuple(out_dims))
