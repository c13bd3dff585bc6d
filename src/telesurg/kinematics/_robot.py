"""URDF loading, forward kinematics and Jacobians through pinocchio.

:class:`RobotModel` is a thin wrapper around a ``pinocchio.Model`` of a serial
chain of revolute joints with one tool frame.  The checked methods validate
their input (and raise :class:`~telesurg.errors.ConfigError`); the ``_unchecked``
ones are for hot paths that validated once at start-up.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from telesurg.errors import ConfigError
from telesurg.kinematics._pose import pose_from_position_rotation

__all__ = ["JointLimits", "RobotModel", "urdf_xml"]

_URDF_PACKAGE = "telesurg.kinematics.urdf"


def urdf_xml(filename: str) -> str:
    """Text of a URDF file shipped with telesurg (``telesurg/kinematics/urdf/``).

    Parameters
    ----------
    filename : str
        ``"phantom_premium_1_5.urdf"`` or ``"robai_8dof.urdf"``.

    Raises
    ------
    ConfigError
        If no such file is shipped.
    """
    resource = resources.files(_URDF_PACKAGE).joinpath(filename)
    if not resource.is_file():
        shipped = sorted(p.name for p in resources.files(_URDF_PACKAGE).iterdir() if p.name.endswith(".urdf"))
        raise ConfigError(f"no URDF named {filename!r} in {_URDF_PACKAGE}; shipped: {shipped}")
    return resource.read_text(encoding="utf-8")


@dataclass(frozen=True)
class JointLimits:
    """Position limits of the joints, radians, each of shape ``(n,)``."""

    lower: NDArray[np.float64]
    upper: NDArray[np.float64]

    @property
    def middle(self) -> NDArray[np.float64]:
        """Mid-range posture ``(lower + upper) / 2``, shape ``(n,)``."""
        return 0.5 * (self.lower + self.upper)

    @property
    def range(self) -> NDArray[np.float64]:
        """Width ``upper - lower`` of each joint's range, shape ``(n,)``."""
        return self.upper - self.lower

    def contains(self, q: ArrayLike, tol: float = 0.0) -> bool:
        """Whether every joint of ``q`` lies within ``[lower - tol, upper + tol]``."""
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))

    def clip(self, q: ArrayLike) -> NDArray[np.float64]:
        """``q`` clamped into the limits (a new array)."""
        return np.clip(np.asarray(q, dtype=float), self.lower, self.upper)


class RobotModel:
    """Forward kinematics and Jacobians of a serial arm loaded from URDF.

    Parameters
    ----------
    model : pinocchio.Model
        A model whose joints are all 1-DOF revolute joints (``nq == nv``).
    tool_frame : str
        The frame (URDF link) that :meth:`fk` and :meth:`jacobian` refer to.
    name : str, optional
        Defaults to the URDF robot name.

    Notes
    -----
    The object owns one ``pinocchio.Data`` buffer: it is cheap but not
    thread-safe; give each thread its own model (:meth:`copy`).  Jacobians
    are expressed in ``LOCAL_WORLD_ALIGNED``: rows ``0:3`` are the linear
    velocity of the tool-frame origin, rows ``3:6`` the angular velocity,
    both in base-frame coordinates.
    """

    def __init__(self, model: pin.Model, tool_frame: str, name: str | None = None) -> None:
        if model.nq != model.nv:
            raise ConfigError(f"only revolute/prismatic chains are supported (nq == nv); found nq={model.nq}, "
                              f"nv={model.nv}")
        if not model.existFrame(tool_frame):
            frames = [f.name for f in model.frames]
            raise ConfigError(f"tool frame {tool_frame!r} not in the model; frames: {frames}")
        self._model = model
        self._data = model.createData()
        self._tool_frame = tool_frame
        self._tool_id = model.getFrameId(tool_frame)
        self.name = name if name is not None else model.name
        lower = np.array(model.lowerPositionLimit, dtype=float)
        upper = np.array(model.upperPositionLimit, dtype=float)
        if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper)) and np.all(lower < upper)):
            raise ConfigError(f"{self.name}: joint limits must be finite with lower < upper")
        lower.setflags(write=False)
        upper.setflags(write=False)
        self._limits = JointLimits(lower, upper)
        self._lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

    @classmethod
    def from_urdf_xml(cls, xml: str, tool_frame: str, name: str | None = None) -> RobotModel:
        """Build a model from URDF text (``pinocchio.buildModelFromXML``)."""
        try:
            model = pin.buildModelFromXML(xml)
        except (RuntimeError, ValueError) as exc:  # pinocchio reports parse errors as these
            raise ConfigError(f"cannot parse URDF: {exc}") from exc
        return cls(model, tool_frame, name)

    def copy(self) -> RobotModel:
        """An independent model (own ``Data`` buffer), e.g. for another thread."""
        return RobotModel(self._model.copy(), self._tool_frame, self.name)

    @property
    def pinocchio_model(self) -> pin.Model:
        """The underlying ``pinocchio.Model`` (do not modify)."""
        return self._model

    @property
    def n_joints(self) -> int:
        """Number of joints ``n``."""
        return int(self._model.nq)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Joint names in the order of ``q``."""
        return tuple(self._model.names[1:])

    @property
    def joint_limits(self) -> JointLimits:
        """Position limits in radians (from the URDF)."""
        return self._limits

    @property
    def tool_frame(self) -> str:
        """Name of the tool frame."""
        return self._tool_frame

    @property
    def frame_names(self) -> tuple[str, ...]:
        """Names of all frames (links, joints) of the model."""
        return tuple(f.name for f in self._model.frames)

    def check_q(self, q: ArrayLike, *, within_limits: bool = False, what: str = "q") -> NDArray:
        """Validated copy of a joint vector: float64, shape ``(n,)``, finite.

        Parameters
        ----------
        q : array_like, shape (n,)
            Joint angles in radians.
        within_limits : bool, default False
            Also require ``q`` to lie within :attr:`joint_limits`.
        what : str, default "q"
            Name used in error messages.

        Raises
        ------
        ConfigError
            On a wrong shape, a non-finite entry or (optionally) a limit violation.
        """
        arr = np.array(q, dtype=float)
        if arr.shape != (self.n_joints,):
            raise ConfigError(f"{self.name}: {what} must have shape ({self.n_joints},); found {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ConfigError(f"{self.name}: {what} must be finite; found {arr.tolist()}")
        if within_limits and not self._limits.contains(arr, tol=1e-12):
            bad = [f"{n}={v:.4f} not in [{lo:.4f}, {hi:.4f}]"
                   for n, v, lo, hi in zip(self.joint_names, arr, self._limits.lower, self._limits.upper, strict=True)
                   if not lo - 1e-12 <= v <= hi + 1e-12]
            raise ConfigError(f"{self.name}: {what} outside the joint limits: {', '.join(bad)}")
        return arr

    def _frame_id(self, frame: str | None) -> int:
        if frame is None:
            return self._tool_id
        if not self._model.existFrame(frame):
            raise ConfigError(f"{self.name}: no frame {frame!r}; frames: {list(self.frame_names)}")
        return int(self._model.getFrameId(frame))

    def fk(self, q: ArrayLike, frame: str | None = None) -> tuple[NDArray, NDArray]:
        """Forward kinematics: pose of ``frame`` (default: the tool) in the base frame.

        Parameters
        ----------
        q : array_like, shape (n,)
            Joint angles, radians.
        frame : str, optional
            Frame name; defaults to :attr:`tool_frame`.

        Returns
        -------
        position_m : ndarray, shape (3,)
            Frame origin in the base frame, metres.
        rotation : ndarray, shape (3, 3)
            Frame orientation (columns: its axes in base coordinates).
        """
        q = self.check_q(q)
        fid = self._frame_id(frame)
        pin.forwardKinematics(self._model, self._data, q)
        placement = pin.updateFramePlacement(self._model, self._data, fid)
        return placement.translation.copy(), placement.rotation.copy()

    def pose(self, q: ArrayLike, frame: str | None = None) -> NDArray:
        """Homogeneous transform ``frame_in_base`` (4, 4) at ``q`` (see :meth:`fk`)."""
        position_m, rotation = self.fk(q, frame)
        return pose_from_position_rotation(position_m, rotation)

    def jacobian(self, q: ArrayLike, frame: str | None = None) -> NDArray:
        """Frame Jacobian ``(6, n)`` in ``LOCAL_WORLD_ALIGNED`` (see the class notes)."""
        q = self.check_q(q)
        fid = self._frame_id(frame)
        return pin.computeFrameJacobian(self._model, self._data, q, fid, self._lwa)

    def manipulability(self, q: ArrayLike) -> float:
        """Yoshikawa manipulability ``sqrt(det(J J^T))`` of the tool Jacobian at ``q``."""
        jac = self.jacobian(q)
        return float(np.sqrt(max(np.linalg.det(jac @ jac.T), 0.0)))

    def random_q(self, rng: np.random.Generator, margin: float = 0.0) -> NDArray:
        """Uniformly random joint angles within the limits shrunk by ``margin`` (radians)."""
        lo = self._limits.lower + margin
        hi = self._limits.upper - margin
        return rng.uniform(lo, hi)
