"""Damped least-squares inverse kinematics with a null-space joint task (eqs. 9-12).

The resolved-rate law is the paper's eq. 10 (task priority, Nakamura,
Hanafusa & Yoshikawa 1987)::

    qdot = J^+ xdot_e + (J_c N)^+ (xdot_c - J_c J^+ xdot_e),   N = I - J^+ J

with the damped least-squares inverse of eq. 11, ``J^+ = J^T (J J^T + lambda^2 I)^-1``.
The damping is adaptive (Nakamura & Hanafusa 1986): ``lambda = 0`` while the
manipulability ``w = sqrt(det(J J^T))`` stays above a threshold ``w0``, and
``lambda^2 = lambda_max^2 (1 - w / w0)^2`` below it, so the solution is the
exact pseudo-inverse away from singularities and stays bounded near them.

The secondary task is a weighted joint-space task, ``X_c = W q`` with target
``W q_c`` and ``xdot_c = k_c W (q_c - q)``: with the default mid-range target
and weights ``1 / range`` it is Liegeois' joint-limit avoidance; the
master/slave mapping uses it to hold the slave wrist at the master's wrist
angles (the paper's "joint constraints").  ``(J_c N)^+`` is itself a damped
inverse: ``J_c N`` has rank ``n - 6`` at most.

The end-effector error is eq. 12, ``e = [P_d - P; 1/2 (n x n_d + s x s_d + a x a_d)]``,
used as ``xdot_e`` of a unit-time step (Newton-Raphson on the pose).

Additions of ours, each needed for a robust 1 kHz solver (documented where
they act, in ``_dls_kernel``): joints that would cross a limit are put on it
and dropped from the step, the rest of the task being re-solved without them
(a simplified saturation in the null space, Flacco et al. 2012); a
backtracking line search on ``|e|^2``; in IK iterations the damping fades with
the residual (as in Levenberg-Marquardt IK) so that targets near a
singularity still converge; step sizes are capped.  The dense algebra of an
iteration runs in numba-compiled kernels; pinocchio supplies ``J`` and the
tool pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from telesurg.errors import ConfigError
from telesurg.kinematics import _dls_kernel as _kernel
from telesurg.kinematics._dls_kernel import ik_iteration
from telesurg.kinematics._pose import check_rotation
from telesurg.kinematics._robot import RobotModel

_compute_frame_jacobian = pin.computeFrameJacobian

__all__ = ["DampedLeastSquaresIK", "IKResult"]


@dataclass(frozen=True)
class IKResult:
    """Outcome of one inverse-kinematics call.

    Attributes
    ----------
    q : ndarray, shape (n,)
        Final joint angles, radians, always within the joint limits (the last
        iterate, also when not converged).
    converged : bool
        Whether both residuals are within the solver's tolerances.
    iterations : int
        Number of joint updates made (line-search halvings included).
    residual_position_m : float
        ``|P_d - P|`` at ``q``, metres.
    residual_orientation_rad : float
        Angle of the rotation between the desired and the reached orientation, radians.
    """

    q: NDArray[np.float64]
    converged: bool
    iterations: int
    residual_position_m: float
    residual_orientation_rad: float


def _check_iterations(max_iterations: object, min_iterations: object) -> None:
    # Local checks, not telesurg._validation's: kinematics is a leaf package (it imports only telesurg.errors).
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, int | np.integer):
        raise ConfigError(f"max_iterations must be an integer; found {max_iterations!r}")
    if max_iterations < 1:
        raise ConfigError(f"max_iterations must be >= 1; found {max_iterations}")
    if (
        isinstance(min_iterations, bool)
        or not isinstance(min_iterations, int | np.integer)
        or not 0 <= min_iterations <= max_iterations
    ):
        raise ConfigError(f"min_iterations must be an integer in [0, max_iterations]; found {min_iterations!r}")


def _secondary_weights(secondary_weights: ArrayLike | None, joint_range: NDArray[np.float64],
                       n: int) -> NDArray[np.float64]:
    """The null-space task's weights (n,): the given ones, or ``1 / range`` (joint-limit avoidance)."""
    if secondary_weights is None:
        return 1.0 / joint_range  # type: ignore[no-any-return]
    weights = np.array(secondary_weights, dtype=float)
    if weights.shape != (n,) or not np.all(np.isfinite(weights)) or np.any(weights < 0):
        raise ConfigError(f"secondary_weights must be {n} finite non-negative numbers; found {secondary_weights!r}")
    return weights


def _manipulability_threshold(threshold: float | None, robot: RobotModel, rest: NDArray[np.float64]) -> float:
    """The damping's manipulability threshold: the given one, or a tenth of the rest pose's manipulability."""
    if threshold is None:
        w0 = 0.1 * robot.manipulability(rest)
        if w0 <= 0.0:
            raise ConfigError(
                "rest_q is singular (zero manipulability): give manipulability_threshold or a non-singular rest_q"
            )
        return float(w0)
    w0 = float(threshold)
    if not (math.isfinite(w0) and w0 > 0.0):
        raise ConfigError(f"manipulability_threshold must be positive; found {threshold!r}")
    return w0


class DampedLeastSquaresIK:
    """Pose IK of a redundant arm by damped least squares with a null-space task.

    Parameters
    ----------
    robot : RobotModel
        The arm; its tool frame is the controlled frame.
    max_iterations : int, default 10
        Most joint updates per call (a 1 kHz loop warm-started from the
        previous solution needs one or two).
    min_iterations : int, default 1
        Joint updates made even when ``q0`` already meets the tolerances, so
        that the secondary task keeps converging while the target rests.
    position_tolerance_m : float, default 1e-5
        Convergence threshold on ``|P_d - P|``.
    orientation_tolerance_rad : float, default 1e-4
        Convergence threshold on the orientation error angle.
    damping_max : float, default 0.05
        ``lambda_max`` of the adaptive damping (units of the Jacobian:
        metres per radian for the position rows).
    damping_error_scale : float, default 0.01
        In IK iterations the damping is scaled by ``min(1, |e| / scale)``
        (``|e| = sqrt(|e_p|^2 + |e_o|^2)`` in m and rad, as in
        Levenberg-Marquardt IK), so that targets close to a singularity still
        converge; :meth:`joint_velocity` always uses the full damping.
    manipulability_threshold : float, optional
        ``w0``; defaults to 0.1 times the manipulability at ``rest_q``.
    rest_q : array_like, shape (n,), optional
        Default target of the secondary task; defaults to mid-range of the limits.
    secondary_weights : array_like, shape (n,), optional
        Weights ``W`` of the joint task; 0 leaves a joint out of it, all zeros
        disables the task.  Defaults to ``1 / range`` of each joint.
    secondary_gain : float, default 0.5
        ``k_c`` in ``xdot_c = k_c W (q_c - q)``, per step.
    secondary_damping : float, default 0.1
        Damping of ``(J_c N)^+``: bounds the secondary gain by ``1 / (2 * 0.1)``
        near algorithmic singularities (where ``J_c N`` loses rank).
    max_secondary_step_rad : float, default 0.002
        The secondary (null-space) part of one update is scaled down so that
        no joint moves more than this: large null-space moves would spoil
        the primary task through the non-linearity of the kinematics.
    max_step_rad : float, default 0.1
        The joint update of one iteration is scaled down so that no joint
        moves more than this.
    max_position_step_m : float, default 0.05
        The position error fed to one step is clipped to this length.

    Notes
    -----
    Joint limits are enforced in every update (a joint that would cross a
    limit is put on it and the task re-solved with the other joints) and,
    with the default secondary task, by Liegeois' joint-limit avoidance.  A
    target out of reach yields ``converged=False`` with the pose the
    iterations reached.  Nothing is remembered between calls (warm starts
    come from ``q0``); the solver owns a copy of the robot model and small
    work buffers, so it is not thread-safe.  Construction compiles the numba
    kernels (a few seconds, once per process).
    """

    def __init__(
        self,
        robot: RobotModel,
        *,
        max_iterations: int = 10,
        min_iterations: int = 1,
        position_tolerance_m: float = 1e-5,
        orientation_tolerance_rad: float = 1e-4,
        damping_max: float = 0.05,
        damping_error_scale: float = 0.01,
        manipulability_threshold: float | None = None,
        rest_q: ArrayLike | None = None,
        secondary_weights: ArrayLike | None = None,
        secondary_gain: float = 0.5,
        secondary_damping: float = 0.1,
        max_secondary_step_rad: float = 0.002,
        max_step_rad: float = 0.1,
        max_position_step_m: float = 0.05,
    ) -> None:
        if not isinstance(robot, RobotModel):
            raise ConfigError(f"robot must be a RobotModel; found {type(robot).__name__}")
        n = robot.n_joints
        _check_iterations(max_iterations, min_iterations)
        for name, value in (
            ("position_tolerance_m", position_tolerance_m),
            ("orientation_tolerance_rad", orientation_tolerance_rad),
            ("damping_max", damping_max),
            ("damping_error_scale", damping_error_scale),
            ("secondary_damping", secondary_damping),
            ("max_secondary_step_rad", max_secondary_step_rad),
            ("max_step_rad", max_step_rad),
            ("max_position_step_m", max_position_step_m),
        ):
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"{name} must be a positive finite number; found {value!r}")
        if not (math.isfinite(secondary_gain) and 0.0 <= secondary_gain <= 1.0):
            raise ConfigError(f"secondary_gain must be in [0, 1]; found {secondary_gain!r}")
        limits = robot.joint_limits
        rest = limits.middle.copy() if rest_q is None else robot.check_q(rest_q, within_limits=True, what="rest_q")
        weights = _secondary_weights(secondary_weights, limits.range, n)
        w0 = _manipulability_threshold(manipulability_threshold, robot, rest)

        self.robot = robot
        self.max_iterations = int(max_iterations)
        self.min_iterations = int(min_iterations)
        self.position_tolerance_m = float(position_tolerance_m)
        self.orientation_tolerance_rad = float(orientation_tolerance_rad)
        self.damping_max = float(damping_max)
        self.damping_error_scale = float(damping_error_scale)
        self.manipulability_threshold = w0
        self.rest_q = rest
        self.secondary_weights = weights
        self.secondary_gain = float(secondary_gain)
        self.secondary_damping = float(secondary_damping)
        self.max_secondary_step_rad = float(max_secondary_step_rad)
        self.max_step_rad = float(max_step_rad)
        self.max_position_step_m = float(max_position_step_m)
        # Precomputed for the hot path.
        self._lower = np.array(limits.lower)  # writable copies: one numba specialisation
        self._upper = np.array(limits.upper)
        self._active = np.flatnonzero(weights > 0.0).astype(np.int64)
        self._w_active = np.ascontiguousarray(weights[self._active])
        self._params = self._kernel_params()
        self._state = _kernel.new_state(n)
        # The solver gets its own copy of the model so that its Data buffer is
        # not shared with callers of robot.fk().
        own = robot.copy()
        self._pin_model = own.pinocchio_model
        self._pin_data = own.pinocchio_model.createData()
        self._tool_id = own.pinocchio_model.getFrameId(own.tool_frame)
        self._lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        # Compile the kernels now (numba JIT, a few seconds once per process)
        # rather than inside the first 1 kHz tick.
        self.solve_unchecked(np.zeros(3), np.eye(3), rest.copy(), rest.copy())

    def _kernel_params(self) -> NDArray[np.float64]:
        """The solver's settings as the kernel's parameter vector (layout ``P_*`` of ``_dls_kernel``)."""
        params = np.empty(_kernel.N_PARAMS)
        params[_kernel.P_TOL_POSITION] = self.position_tolerance_m
        params[_kernel.P_TOL_ORIENTATION] = self.orientation_tolerance_rad
        params[_kernel.P_MAX_POSITION_STEP] = self.max_position_step_m
        params[_kernel.P_MAX_STEP] = self.max_step_rad
        params[_kernel.P_MAX_SECONDARY_STEP] = self.max_secondary_step_rad
        params[_kernel.P_DAMPING_MAX2] = self.damping_max**2
        params[_kernel.P_MANIPULABILITY_THRESHOLD] = self.manipulability_threshold
        params[_kernel.P_SECONDARY_GAIN] = self.secondary_gain
        params[_kernel.P_SECONDARY_DAMPING2] = self.secondary_damping**2
        params[_kernel.P_DAMPING_ERROR_SCALE] = self.damping_error_scale
        return params

    def solve(self, position_m: ArrayLike, rotation: ArrayLike, q0: ArrayLike,
              q_secondary: ArrayLike | None = None) -> IKResult:
        """Joint angles that put the tool frame at a desired pose.

        Parameters
        ----------
        position_m : array_like, shape (3,)
            Desired tool position ``P_d`` in the base frame, metres.
        rotation : array_like, shape (3, 3)
            Desired tool orientation ``R_d = (n_d s_d a_d)``.
        q0 : array_like, shape (n,)
            Start (warm start: the previous solution); clamped into the limits.
        q_secondary : array_like, shape (n,), optional
            Target of the secondary joint task (entries with zero weight are
            ignored); defaults to :attr:`rest_q`.

        Returns
        -------
        IKResult

        Raises
        ------
        ConfigError
            On malformed input (never on non-convergence).
        """
        position_m, rotation, q0, q_secondary = self.check_inputs(position_m, rotation, q0, q_secondary)
        return self.solve_unchecked(position_m, rotation, q0, q_secondary)

    def check_inputs(self, position_m: ArrayLike, rotation: ArrayLike, q0: ArrayLike,
                     q_secondary: ArrayLike | None = None) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """Validated float64 copies of :meth:`solve`'s arguments (for :meth:`solve_unchecked`)."""
        p = np.array(position_m, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ConfigError(f"position_m must be 3 finite numbers (metres); found {position_m!r}")
        r = check_rotation(rotation, "rotation")
        q = self.robot.check_q(q0, what="q0")
        qc = self.rest_q.copy() if q_secondary is None else self.robot.check_q(q_secondary, what="q_secondary")
        return p, r, q, qc

    def joint_velocity(self, q: ArrayLike, twist: ArrayLike, q_secondary: ArrayLike | None = None) -> NDArray:
        """Joint velocity of eq. 10 for a desired tool twist (one resolved-rate step).

        Parameters
        ----------
        q : array_like, shape (n,)
            Current joint angles, radians.
        twist : array_like, shape (6,)
            ``xdot_e``: linear (m/s) then angular (rad/s) velocity of the tool,
            base coordinates (the Jacobian's ``LOCAL_WORLD_ALIGNED`` convention).
        q_secondary : array_like, shape (n,), optional
            Target of the secondary task (default :attr:`rest_q`); the task
            velocity is ``xdot_c = secondary_gain * W (q_secondary - q)``.

        Returns
        -------
        ndarray, shape (n,)
            ``qdot`` in rad/s, not scaled or clamped.
        """
        q = self.robot.check_q(q, what="q")
        xdot = np.array(twist, dtype=float)
        if xdot.shape != (6,) or not np.all(np.isfinite(xdot)):
            raise ConfigError(f"twist must be 6 finite numbers; found {twist!r}")
        qc = self.rest_q if q_secondary is None else self.robot.check_q(q_secondary, what="q_secondary")
        jac = self.robot.jacobian(q)
        qdot = np.empty(self.robot.n_joints)
        _kernel.joint_rate(jac, xdot, q, qc, self._active, self._w_active, np.ones(self.robot.n_joints), self._params,
                           1.0, math.inf, qdot)
        return qdot

    def damping(self, q: ArrayLike) -> float:
        """Damping ``lambda`` of eq. 11 at ``q``: 0 away from singularities.

        This is the value :meth:`joint_velocity` uses; IK iterations scale it
        down further with the residual (``damping_error_scale``).
        """
        jac = self.robot.jacobian(q)
        return math.sqrt(_kernel.damping2(jac, self._params))

    def solve_unchecked(self, position_m: NDArray, rotation: NDArray, q0: NDArray, q_secondary: NDArray) -> IKResult:
        """:meth:`solve` without input validation, for the 1 kHz loop.

        All arguments must be C-contiguous float64 arrays of the right shapes
        (as returned by :meth:`check_inputs`); ``q_secondary`` is required.
        ``q0`` is not modified.  Per call no joint moves by more than
        ``max_iterations * max_step_rad``: in a real-time loop choose these
        from the joint speed limits and the period.  Not thread-safe (one
        line-search buffer per solver).
        """
        model, data, fid = self._pin_model, self._pin_data, self._tool_id
        lwa = self._lwa
        lower, upper = self._lower, self._upper
        active, w, params = self._active, self._w_active, self._params
        if not q_secondary.flags.writeable:  # e.g. SLAVE_READY_Q; avoids a second JIT compile
            q_secondary = q_secondary.copy()
        residuals = np.empty(2)
        state = self._state
        state[_kernel.S_MERIT] = -1.0
        state[_kernel.S_HALVINGS] = 0.0
        q = np.clip(q0, lower, upper)
        max_it, min_it = self.max_iterations, self.min_iterations
        iterations = 0
        while True:
            jac = _compute_frame_jacobian(model, data, q, fid, lwa)
            code = ik_iteration(jac, data.oMf[fid].homogeneous, position_m, rotation, q, q_secondary, lower, upper,
                                active, w, params, iterations < max_it, iterations < min_it, state, residuals)
            if code != _kernel.STEPPED:
                break
            iterations += 1
        return IKResult(q, code == _kernel.CONVERGED, iterations, float(residuals[0]), float(residuals[1]))
