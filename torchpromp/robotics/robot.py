"""Robot models: the bundled URDF arms, the :class:`Robot` module and :func:`load_robot`.

A thin, batched, dtype/device-aware wrapper around a `pytorch_kinematics
<https://github.com/UM-ARM-Lab/pytorch_kinematics>`_ serial chain: forward kinematics and
Jacobians. Two arms ship with the package (kinematic models only,
``torchpromp/robotics/urdf``):

* ``"kuka_lwr4"``   -- KUKA LWR 4+, flange at (0, 0, 1.1785) m for q = 0;
* ``"kuka_iiwa14"`` -- KUKA LBR iiwa 14 R820, flange at (0, 0, 1.306) m for q = 0.

Shapes: ``n`` = number of joints (7 for both arms); ``...`` = any leading (batch, time) dims.
All angles are in radians, all lengths in metres.

``pytorch_kinematics`` is an optional dependency (``pip install torchpromp[kinematics]``);
it is imported lazily, on the first robot built, so ``import torchpromp`` works without it.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from ..data.validation import check_integer
from .resolve import (
    ROBOT_NAMES,
    import_pytorch_kinematics,
    leaf_links,
    parse_urdf,
    resolve_urdf,
    robot_data_dirs,
)

__all__ = ["FK_CHUNK", "ROBOT_NAMES", "Robot", "load_robot", "robot_data_dirs"]

#: configurations per forward-kinematics call: ``pytorch_kinematics`` forms ``(frames, B,
#: 4, 4)`` temporaries, which fall out of cache for large B (65k configurations of the LWR
#: in one call took 2x the time of 4096-configuration chunks on the 2-core CPU,
#: bit-identical results)
FK_CHUNK = 4096

# A bent, non-singular posture (elbow and wrist flexed) used as the default IK start for
# 7-joint arms; signs are irrelevant for singularity, the joints 2/4/6 just must not be 0.
_DEFAULT_POSTURE_7 = (0.0, 0.5, 0.0, -1.2, 0.0, 0.6, 0.0)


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
        dtype: floating dtype of the chain (default float64).
        device: device of the chain (default the CPU).
        urdf_path: the file the URDF text came from, if any (kept for ``repr``/errors).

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
        if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
            raise TypeError(f"dtype must be a floating torch.dtype (e.g. torch.float64 or "
                            f"torch.float32), got {dtype!r}")
        pk = import_pytorch_kinematics()
        self.name = str(name)
        self.urdf_path = Path(urdf_path) if urdf_path is not None else None
        where = f" in '{self.urdf_path}'" if self.urdf_path is not None else ""
        full = parse_urdf(pk, urdf, self.urdf_path)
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
        """The line ``nn.Module`` prints inside ``Robot(...)``: name, joints, end link,
        dtype and device."""
        return (
            f"name={self.name!r}, n_joints={self.n_joints}, end_link={self.end_link!r}, "
            f"dtype={self.dtype}, device={self.device}"
        )

    # ----------------------------------------------------------------- helpers
    def as_joints(self, q, what: str = "q") -> torch.Tensor:
        """Joint values as a tensor of the robot's dtype and device, checked to have ``n`` joints.

        Args:
            q: joint values ``(..., n)`` (array-like or tensor).
            what: the argument's name, used in the error message.

        Returns:
            ``(..., n)`` tensor (no copy when ``q`` already has the dtype and device).

        Raises:
            ValueError: the last dimension is not ``n`` (or ``q`` is a scalar).
        """
        q = torch.as_tensor(q, dtype=self.dtype, device=self.device)
        if q.ndim == 0 or q.shape[-1] != self.n_joints:
            got = "a scalar" if q.ndim == 0 else f"{q.shape[-1]} (shape {tuple(q.shape)})"
            raise ValueError(
                f"{what}: expected {self.n_joints} joint values in the last dimension, got {got}"
            )
        return q

    def default_posture(self) -> torch.Tensor:
        """A bent, non-singular joint configuration inside the limits.

        Returns:
            ``(n,)``: ``[0, 0.5, 0, -1.2, 0, 0.6, 0]`` rad for 7-joint arms, else the
            limits' mid-points (0 for an unlimited joint).
        """
        lo, hi = self.joint_limits.unbind(-1)
        if self.n_joints == 7:
            q = torch.tensor(_DEFAULT_POSTURE_7, dtype=self.dtype, device=self.device)
        else:
            mid = 0.5 * (lo + hi)
            q = torch.where(torch.isfinite(mid), mid, torch.zeros_like(mid))
        return torch.minimum(torch.maximum(q, lo), hi)

    def clamp(self, q) -> torch.Tensor:
        """Clamp joint values to the joint limits.

        Args:
            q: joint values ``(..., n)``.

        Returns:
            ``(..., n)`` clamped copy.
        """
        q = self.as_joints(q)
        lo, hi = self.joint_limits.unbind(-1)
        return torch.minimum(torch.maximum(q, lo), hi)

    def within_limits(self, q, atol: float = 0.0) -> torch.Tensor:
        """Whether every joint is within its limits.

        Args:
            q: joint values ``(..., n)``.
            atol: tolerance (rad) by which the limits are widened.

        Returns:
            boolean ``(...,)``.
        """
        q = self.as_joints(q)
        lo, hi = self.joint_limits.unbind(-1)
        return ((q >= lo - atol) & (q <= hi + atol)).all(dim=-1)

    def sample_configurations(
        self, n: int, generator: torch.Generator | None = None, margin: float = 0.0
    ) -> torch.Tensor:
        """Joint configurations drawn uniformly within the joint limits.

        Args:
            n: number of configurations.
            generator: CPU random generator (the draw happens on the CPU, then is moved).
            margin: the limits are shrunk by this many radians on each side.

        Returns:
            ``(n, n_joints)`` in the robot's dtype and device.

        Raises:
            ValueError: a joint has an infinite limit.
        """
        n = check_integer("sample_configurations: n", n, 0)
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
        q = self.as_joints(q)
        lead = q.shape[:-1]
        flat = q.reshape(-1, self.n_joints)
        if flat.shape[0] == 0:
            return q.new_zeros(*lead, 4, 4)
        parts = [self.chain.forward_kinematics(c).get_matrix() for c in flat.split(FK_CHUNK)]
        m = parts[0] if len(parts) == 1 else torch.cat(parts)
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
        q = self.as_joints(q)
        lead = q.shape[:-1]
        flat = q.reshape(-1, self.n_joints)
        if flat.shape[0] == 0:
            return q.new_zeros(*lead, 6, self.n_joints)
        return self.chain.jacobian(flat).reshape(*lead, 6, self.n_joints)

    def position_jacobian(self, q) -> torch.Tensor:
        """Position Jacobian d(end-effector position)/dq.

        Args:
            q: joint values ``(..., n)``.

        Returns:
            ``(..., 3, n)``.
        """
        return self.jacobian(q)[..., :3, :]

    def position_and_jacobian(self, q) -> tuple[torch.Tensor, torch.Tensor]:
        """End-effector positions and position Jacobians from a single FK pass.

        Args:
            q: joint values ``(B, n)`` (one batch dimension).

        Returns:
            ``(p, J)``: positions ``(B, 3)`` in metres and position Jacobians ``(B, 3, n)``.
        """
        flat = self.as_joints(q)
        if flat.ndim != 2:
            raise ValueError(f"q: expected shape (B, {self.n_joints}), got {tuple(flat.shape)}")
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
        dtype: floating dtype of the returned module (default float64).
        device: device of the returned module (default the CPU).

    Returns:
        a :class:`Robot`.

    Raises:
        FileNotFoundError: the URDF does not exist (the message names the path and the
            known robot names).
        ValueError: ``end_link`` is not a link of the URDF (the message lists the links),
            or the file is not a URDF.
        TypeError: ``dtype`` is not a floating ``torch.dtype``.
    """
    if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
        raise TypeError(f"load_robot: dtype must be a floating torch.dtype (e.g. "
                        f"torch.float64 or torch.float32), got {dtype!r}")
    path, default_end, name = resolve_urdf(name_or_path)
    data = path.read_bytes()
    if end_link is None:
        end_link = default_end
    if end_link is None:
        pk = import_pytorch_kinematics()
        full = parse_urdf(pk, data, path)
        leaves = leaf_links(full)
        if len(leaves) != 1:
            raise ValueError(
                f"'{path}' has {len(leaves)} leaf links {leaves}; pass end_link= "
                f"(available links: {list(full.get_frame_names(exclude_fixed=False))})"
            )
        end_link = leaves[0]
    return Robot(data, end_link, name=name, dtype=dtype, device=device, urdf_path=path)
