"""The tele-operated trocar insertion in a 1 kHz closed loop (the paper's study, section 3.2).

One tick, in order::

    master:  slave wrench received (feedback delay) ──► haptic rendering (NA / HA / PEDA)
             ──► force on the hand ──► operator (perception, decisions) ──► hand dynamics
             ──► stylus pose ──► master joints (closed-form IK) ──► mapping (section 2.5)
    slave:   mapped pose received (command delay) ──► DLS IK (eqs. 9-12) ──► joints
             ──► forward kinematics ──► trocar tip ──► layered tissue (punctures, friction)
             ──► sensed wrench ──► sent back

* The hand (:class:`~telesurg.sim.Teleoperator`) is a mass on the operator's
  impedance; the force the master renders adds to its dynamics, integrated
  semi-implicitly (damping implicit) at the loop rate.
* The master's joints come from the stylus pose by the PHANToM's closed-form
  inverse kinematics (the same equations as
  :func:`telesurg.kinematics.master_q_from_stylus_pose`, compiled); the
  mapped slave pose is :class:`~telesurg.kinematics.MasterSlaveMapping`'s
  (precomputed as one affine map), with the master's wrist angles as the
  slave IK's null-space target (the paper's joint constraints).
* The slave is a stiff position servo: its joints are the IK solution,
  warm-started from the last tick; the trocar tip is its forward kinematics.
  Its roll rate about the trocar axis drives the tissue's twisting friction.
* The sensor reads the tissue's wrench (the tool's load on the tissue); the
  master renders it in the chosen mode (:class:`~telesurg.haptics.HapticRenderer`:
  scaling, PED assistance with one GMR query, saturation, passivity guard).
* Delays: one tick each way by default (the paper's 1 kHz UDP link on a
  100 Mb/s LAN).

Everything the three conditions share is identical -- the participant, the
trial's random draws (patient, tremor, drift, phases), the visual feedback;
only what the master renders differs.

Metrics of a trial (:class:`TrialResult`)
-----------------------------------------
``PD``  penetration depth: the deepest trocar-tip ``z`` reached, mm below the
        skin at rest (as :attr:`telesurg.sim.InsertionTruth.max_depth_mm`).
``PF``  peak force: the largest magnitude of the slave's sensed force, N.
``DV``  instrument deviation: the largest lateral distance, while the tip is
        in the tissue (after skin contact, ``z > 0``), between the tip and
        the expert mean trajectory -- the skin entry point plus the expert
        model's mean lateral deviation at that depth (GMR, the same reference
        the model was trained on and the assistance constrains), mm.
``completed``  the trocar went through (the last layer was punctured).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from functools import cache
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from telesurg.errors import ConfigError
from telesurg.sim._novice import Teleoperator, TeleoperatorParams
from telesurg.sim._patient import TissueParams, sample_tissue
from telesurg.sim._tissue import LayeredTissue, PunctureEvent

if TYPE_CHECKING:  # heavy imports (numba, pinocchio, scipy) are deferred to first use
    from telesurg.haptics import AssistanceParams, FeedbackMode, ForceScaling, HapticRenderer
    from telesurg.model import ExpertModel

#: Default motion scale (``telesurg.kinematics.DEFAULT_MOTION_SCALE``, not imported
#: here to keep ``import telesurg.sim`` light; a test checks they agree).
_DEFAULT_MOTION_SCALE = 0.5

__all__ = ["ClosedLoop", "ClosedLoopConfig", "TrialResult", "TRACE_COLUMNS"]

#: Columns of :attr:`TrialResult.trace` (one row per recorded tick).
TRACE_COLUMNS: tuple[str, ...] = (
    "t_s",
    "tip_x_mm", "tip_y_mm", "tip_z_mm",
    "fx_N", "fy_N", "fz_N",
    "tx_Nm", "ty_Nm", "tz_Nm",
    "master_fx_N", "master_fy_N", "master_fz_N",
    "hand_x_mm", "hand_y_mm", "hand_z_mm",
    "flags",
    "energy_J",
)


@dataclass(frozen=True)
class ClosedLoopConfig:
    """Settings of the closed loop (the same for every condition).

    Parameters
    ----------
    dt_s : float, default 1e-3
        Tick, s (the paper's 1 kHz).
    max_duration_s : float, default 60.0
        Time limit of a trial, s.
    command_delay_steps, feedback_delay_steps : int, default 1
        Transport delay master -> slave and slave -> master, ticks (>= 0).
    motion_scale : float, default 0.5 (``telesurg.kinematics.DEFAULT_MOTION_SCALE``)
        Slave motion per master motion.
    scaling : ForceScaling, optional
        Slave-to-master wrench scaling and the device's limits (default ``ForceScaling()``).
    assistance : AssistanceParams, optional
        The PED assistance law (default ``AssistanceParams()``; its
        ``motion_scale`` is set to this one's).
    passivity : bool, default True
        Run the passivity controller (HA and PEDA).
    trace_every : int, default 10
        Keep one tick in ``trace_every`` in the returned trace (metrics use every tick).
    """

    dt_s: float = 1e-3
    max_duration_s: float = 60.0
    command_delay_steps: int = 1
    feedback_delay_steps: int = 1
    motion_scale: float = _DEFAULT_MOTION_SCALE
    scaling: ForceScaling | None = None
    assistance: AssistanceParams | None = None
    passivity: bool = True
    trace_every: int = 10

    def __post_init__(self) -> None:
        from telesurg.haptics import AssistanceParams, ForceScaling

        if self.scaling is None:
            object.__setattr__(self, "scaling", ForceScaling())
        if self.assistance is None:
            object.__setattr__(self, "assistance", AssistanceParams())
        for name in ("dt_s", "max_duration_s", "motion_scale"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"ClosedLoopConfig.{name} must be a finite number > 0, found {v!r}")
        for name in ("command_delay_steps", "feedback_delay_steps", "trace_every"):
            v = getattr(self, name)
            lo = 1 if name == "trace_every" else 0
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
                raise ConfigError(f"ClosedLoopConfig.{name} must be an integer >= {lo}, found {v!r}")
        if not isinstance(self.scaling, ForceScaling):
            raise ConfigError(f"ClosedLoopConfig.scaling must be a ForceScaling, found {type(self.scaling).__name__}")
        if not isinstance(self.assistance, AssistanceParams):
            raise ConfigError(
                f"ClosedLoopConfig.assistance must be an AssistanceParams, found {type(self.assistance).__name__}"
            )
        if self.assistance.motion_scale != self.motion_scale:
            object.__setattr__(self, "assistance", replace(self.assistance, motion_scale=float(self.motion_scale)))
        if self.max_duration_s / self.dt_s > 3.6e6:
            raise ConfigError("ClosedLoopConfig: more than 3.6 million ticks per trial; shorten max_duration_s")

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary."""
        if self.scaling is None or self.assistance is None:  # pragma: no cover - set in __post_init__
            raise ConfigError("ClosedLoopConfig was not initialised")
        return {
            "dt_s": self.dt_s,
            "max_duration_s": self.max_duration_s,
            "command_delay_steps": self.command_delay_steps,
            "feedback_delay_steps": self.feedback_delay_steps,
            "motion_scale": self.motion_scale,
            "force_scale": self.scaling.force_scale,
            "torque_scale": self.scaling.torque_scale,
            "slave_force_range_N": self.scaling.slave_force_range_N,
            "slave_torque_range_Nm": self.scaling.slave_torque_range_Nm,
            "peak_force_N": self.scaling.peak_force_N,
            "peak_torque_Nm": self.scaling.peak_torque_Nm,
            "assistance": {
                "stiffness_N_per_mm": self.assistance.stiffness_N_per_mm,
                "n_sigma": self.assistance.n_sigma,
                "max_depth_mm": self.assistance.max_depth_mm,
                "damping_N_s_per_m": self.assistance.damping_N_s_per_m,
                "force_gain": self.assistance.force_gain,
                "torque_gain": self.assistance.torque_gain,
            },
            "passivity": self.passivity,
        }


@dataclass(frozen=True, eq=False)
class TrialResult:
    """One simulated trial: metrics and (decimated) traces.

    Attributes
    ----------
    mode : FeedbackMode
    penetration_depth_mm : float
        PD: deepest tip ``z``, mm.
    peak_force_N : float
        PF: largest ``|F|`` at the slave, N.
    deviation_mm : float
        DV: largest lateral distance from the expert mean trajectory in the tissue, mm.
    completed : bool
        The trocar went through the wall.
    finished : bool
        The operator finished the task (arrest, hold, retraction) within the time limit.
    breakthrough_depth_mm : float
        Tip ``z`` at the last puncture (NaN if none), mm.
    breakthrough_time_s, arrest_time_s : float
        When the trocar went through and when the operator arrested (NaN if never), s.
    arrest_cue : str
        What made the operator stop: ``"haptic+visual"`` (a felt pop then the
        video), ``"visual"`` (the video alone) or ``"none"``.
    duration_s : float
    punctures : tuple of PunctureEvent
    pops_felt : int
        Pops the operator felt (HA, PEDA).
    assistance_fraction : float
        Fraction of ticks with an assistance constraint active (PEDA).
    saturated_fraction : float
        Fraction of ticks with the rendered force at the device limit.
    passivity_fraction : float
        Fraction of ticks in which the passivity controller acted.
    master_unreachable_fraction : float
        Fraction of ticks with the hand outside the master's reach.
    ik_unconverged_fraction : float
        Fraction of ticks in which the slave IK did not reach its tolerances
        (10 um, 1e-4 rad) within its iterations.
    energy_J, dissipated_J : float
        Final observed energy of the master port and the energy dissipated by the guard, J.
    trace : ndarray, shape (n, len(TRACE_COLUMNS))
        Every ``trace_every``-th tick (see :data:`TRACE_COLUMNS`).
    """

    mode: FeedbackMode
    penetration_depth_mm: float
    peak_force_N: float
    deviation_mm: float
    completed: bool
    finished: bool
    breakthrough_depth_mm: float
    breakthrough_time_s: float
    arrest_time_s: float
    arrest_cue: str
    duration_s: float
    punctures: tuple[PunctureEvent, ...]
    pops_felt: int
    assistance_fraction: float
    saturated_fraction: float
    passivity_fraction: float
    master_unreachable_fraction: float
    ik_unconverged_fraction: float
    energy_J: float
    dissipated_J: float
    trace: NDArray[np.float64]

    def column(self, name: str) -> NDArray[np.float64]:
        """One column of :attr:`trace` by name."""
        try:
            return self.trace[:, TRACE_COLUMNS.index(name)]
        except ValueError:
            raise ConfigError(f"no trace column {name!r}; columns: {list(TRACE_COLUMNS)}") from None

    def metrics(self) -> dict[str, Any]:
        """The trial's metrics as a JSON-able dict (``PD_mm``, ``PF_N``, ``DV_mm``, ...)."""

        def f(v: float) -> float | None:
            return None if not math.isfinite(v) else float(v)

        return {
            "PD_mm": float(self.penetration_depth_mm),
            "PF_N": float(self.peak_force_N),
            "DV_mm": float(self.deviation_mm),
            "completed": bool(self.completed),
            "finished": bool(self.finished),
            "breakthrough_depth_mm": f(self.breakthrough_depth_mm),
            "breakthrough_time_s": f(self.breakthrough_time_s),
            "arrest_time_s": f(self.arrest_time_s),
            "arrest_cue": self.arrest_cue,
            "duration_s": float(self.duration_s),
            "pops_felt": int(self.pops_felt),
            "assistance_fraction": float(self.assistance_fraction),
            "saturated_fraction": float(self.saturated_fraction),
            "passivity_fraction": float(self.passivity_fraction),
            "master_unreachable_fraction": float(self.master_unreachable_fraction),
            "ik_unconverged_fraction": float(self.ik_unconverged_fraction),
            "energy_J": float(self.energy_J),
            "dissipated_J": float(self.dissipated_J),
        }


# ---------------------------------------------------------------------------------- kernels
# Plain functions compiled with numba on first use (see _kernels), so that importing
# telesurg.sim does not import numba.
def _master_chain_py(
    h: np.ndarray,
    roll: float,
    m_ref: np.ndarray,
    m2p: np.ndarray,
    r_home: np.ndarray,
    a: np.ndarray,
    c: np.ndarray,
    b: np.ndarray,
    l1: float,
    l2: float,
    q_m: np.ndarray,
    tgt_p: np.ndarray,
    tgt_r: np.ndarray,
    q_sec: np.ndarray,
) -> bool:  # pragma: no cover - compiled
    """Hand position -> stylus pose -> master joints -> mapped slave target.

    ``h`` (3,): hand/stylus displacement, master mm in port axes; the gimbal
    centre is ``m_ref + m2p^T h / 1000`` (m).  The stylus orientation is
    ``r_home Rz(roll)``.  Writes the master joints ``q_m`` (6,) by the
    closed form of :func:`telesurg.kinematics.master_q_from_stylus_pose`,
    the slave target ``tgt_p = a p + c``, ``tgt_r = b R`` (slave base) and
    the mapped wrist ``q_sec[5:8] = q_m[3:6]``.  False if out of reach.
    """
    p0 = m_ref[0] + 1e-3 * (m2p[0, 0] * h[0] + m2p[1, 0] * h[1] + m2p[2, 0] * h[2])
    p1 = m_ref[1] + 1e-3 * (m2p[0, 1] * h[0] + m2p[1, 1] * h[1] + m2p[2, 1] * h[2])
    p2 = m_ref[2] + 1e-3 * (m2p[0, 2] * h[0] + m2p[1, 2] * h[1] + m2p[2, 2] * h[2])
    cr = math.cos(roll)
    sr = math.sin(roll)
    rot = np.empty((3, 3))
    for i in range(3):
        rot[i, 0] = r_home[i, 0] * cr + r_home[i, 1] * sr
        rot[i, 1] = -r_home[i, 0] * sr + r_home[i, 1] * cr
        rot[i, 2] = r_home[i, 2]
    # Closed-form master IK (Cavusoglu et al. 2002; see _master.py).
    x = p0
    y = p1 - l2
    z = p2 + l1
    r = math.hypot(x, z)
    ok = r > 1e-9
    theta0 = math.atan2(-x, z)
    cos_beta = (r * r + y * y - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    if cos_beta > 1.0 or cos_beta < -1.0:
        ok = False
        cos_beta = min(1.0, max(-1.0, cos_beta))
    beta = -math.acos(cos_beta)
    theta1 = math.atan2(y, r) - math.atan2(l2 * math.sin(beta), l1 + l2 * math.cos(beta))
    theta2 = beta + 0.5 * math.pi
    t3 = theta1 + theta2
    c0 = math.cos(theta0)
    s0 = math.sin(theta0)
    c3 = math.cos(t3)
    s3 = math.sin(t3)
    # base = Ry(-theta0) Rx(-t3) Rx(pi); gimbal = base^T rot.
    base = np.empty((3, 3))
    base[0, 0] = c0
    base[0, 1] = -(s0 * s3)
    base[0, 2] = -(-s0 * c3)
    base[1, 0] = 0.0
    base[1, 1] = -c3
    base[1, 2] = -s3
    base[2, 0] = s0
    base[2, 1] = c0 * s3
    base[2, 2] = -(c0 * c3)
    g02 = base[0, 0] * rot[0, 2] + base[1, 0] * rot[1, 2] + base[2, 0] * rot[2, 2]
    g12 = base[0, 1] * rot[0, 2] + base[1, 1] * rot[1, 2] + base[2, 1] * rot[2, 2]
    g22 = base[0, 2] * rot[0, 2] + base[1, 2] * rot[1, 2] + base[2, 2] * rot[2, 2]
    g00 = base[0, 0] * rot[0, 0] + base[1, 0] * rot[1, 0] + base[2, 0] * rot[2, 0]
    g01 = base[0, 0] * rot[0, 1] + base[1, 0] * rot[1, 1] + base[2, 0] * rot[2, 1]
    q_m[0] = theta0
    q_m[1] = theta1
    q_m[2] = theta2
    q_m[4] = math.asin(max(-1.0, min(1.0, g02)))
    q_m[3] = math.atan2(-g12, g22)
    q_m[5] = math.atan2(-g01, g00)
    for i in range(3):
        tgt_p[i] = a[i, 0] * p0 + a[i, 1] * p1 + a[i, 2] * p2 + c[i]
        for j in range(3):
            tgt_r[i, j] = b[i, 0] * rot[0, j] + b[i, 1] * rot[1, j] + b[i, 2] * rot[2, j]
    q_sec[5] = q_m[3]
    q_sec[6] = q_m[4]
    q_sec[7] = q_m[5]
    return ok


def _tip_in_port_py(hom: np.ndarray, port_r: np.ndarray, port_t: np.ndarray, out: np.ndarray) -> None:
    """Tool pose (4x4, slave base) -> ``out = (x, y, z, roll)`` in the port frame (mm, rad)."""
    d0 = hom[0, 3] - port_t[0]
    d1 = hom[1, 3] - port_t[1]
    d2 = hom[2, 3] - port_t[2]
    for i in range(3):
        out[i] = 1e3 * (port_r[0, i] * d0 + port_r[1, i] * d1 + port_r[2, i] * d2)
    r00 = port_r[0, 0] * hom[0, 0] + port_r[1, 0] * hom[1, 0] + port_r[2, 0] * hom[2, 0]
    r10 = port_r[0, 1] * hom[0, 0] + port_r[1, 1] * hom[1, 0] + port_r[2, 1] * hom[2, 0]
    out[3] = math.atan2(r10, r00)


@cache
def _kernels() -> tuple[Any, Any]:
    """The compiled ``(_master_chain, _tip_in_port)`` (numba, cached on disk)."""
    from numba import njit

    return (njit(cache=True, nogil=True)(_master_chain_py), njit(cache=True, nogil=True)(_tip_in_port_py))


class ClosedLoop:
    """The tele-operated insertion: master, mapping, slave IK, tissue, haptic feedback, operator.

    Parameters
    ----------
    model : ExpertModel
        Fitted expert model: the PED assistance's region and the DV reference.
    config : ClosedLoopConfig, optional
        Defaults to ``ClosedLoopConfig()``.

    Notes
    -----
    Construction loads both URDFs, builds the slave's IK solver and the three
    renderers and compiles the kernels (about a second); one object then runs
    any number of trials (:meth:`run_trial`).  Not thread-safe.

    Examples
    --------
    >>> import numpy as np                                          # doctest: +SKIP
    >>> from telesurg.sim import ClosedLoop, sample_teleoperator   # doctest: +SKIP
    >>> loop = ClosedLoop(model)                                     # doctest: +SKIP
    >>> who = sample_teleoperator(np.random.default_rng(1))          # doctest: +SKIP
    >>> res = loop.run_trial(who, "PEDA", np.random.default_rng(2))  # doctest: +SKIP
    >>> res.completed                                                # doctest: +SKIP
    True
    """

    def __init__(self, model: ExpertModel, config: ClosedLoopConfig | None = None) -> None:
        from telesurg.haptics import FeedbackMode, HapticRenderer, PEDAssistance
        from telesurg.kinematics import (
            PHANTOM_L1_M,
            PHANTOM_L2_M,
            SLAVE_READY_Q,
            DampedLeastSquaresIK,
            MasterSlaveMapping,
            load_master,
            load_slave,
            mapping_secondary_weights,
        )
        from telesurg.model import ExpertModel

        if not isinstance(model, ExpertModel):
            raise ConfigError(f"model must be a fitted ExpertModel, found {type(model).__name__}")
        self.config = ClosedLoopConfig() if config is None else config
        if not isinstance(self.config, ClosedLoopConfig):
            raise ConfigError(f"config must be a ClosedLoopConfig, found {type(self.config).__name__}")
        cfg = self.config
        self.model = model
        self.master = load_master()
        self.slave = load_slave()
        self.mapping = MasterSlaveMapping(motion_scale=cfg.motion_scale)
        self.ik = DampedLeastSquaresIK(
            self.slave, rest_q=SLAVE_READY_Q, secondary_weights=mapping_secondary_weights(self.slave)
        )
        self._ik_start = DampedLeastSquaresIK(
            self.slave, rest_q=SLAVE_READY_Q, secondary_weights=mapping_secondary_weights(self.slave),
            max_iterations=200,
        )
        self._assist = PEDAssistance(model, cfg.assistance)
        self.renderers = {
            mode: HapticRenderer(
                mode, scaling=cfg.scaling, assistance=self._assist if mode is FeedbackMode.PEDA else None,
                dt_s=cfg.dt_s, passivity=cfg.passivity,
            )
            for mode in FeedbackMode
        }
        m = self.mapping
        port = m.port_in_slave_base
        self._port_r = np.ascontiguousarray(port[:3, :3])
        self._port_t = np.ascontiguousarray(port[:3, 3])
        m2p = np.ascontiguousarray(m.master2port)
        self._m2p = m2p
        self._m_ref = np.ascontiguousarray(m.master_reference_m, dtype=np.float64)
        self._a = np.ascontiguousarray(m.motion_scale * (self._port_r @ m2p))
        self._c = np.ascontiguousarray(
            self._port_r @ (m.reference_tip_in_port_m - m.motion_scale * (m2p @ self._m_ref)) + self._port_t
        )
        self._b = np.ascontiguousarray(self._port_r @ m2p)
        _, r_home = self.master.fk(np.zeros(6))
        self._r_home = np.ascontiguousarray(r_home)
        self._ref_tip_mm = 1e3 * np.asarray(m.reference_tip_in_port_m, dtype=np.float64)
        pm = self.slave.pinocchio_model
        self._pin_model = pm
        self._pin_data = pm.createData()
        self._tool_id = pm.getFrameId(self.slave.tool_frame)
        self._l1 = PHANTOM_L1_M
        self._l2 = PHANTOM_L2_M
        self._ready_q = np.array(SLAVE_READY_Q)
        self._master_chain, self._tip_in_port = _kernels()
        # Compile the kernels now.
        self._warm()

    def _warm(self) -> None:
        q_m = np.zeros(6)
        tp = np.zeros(3)
        tr = np.zeros((3, 3))
        qs = self._ready_q.copy()
        self._master_chain(np.zeros(3), 0.0, self._m_ref, self._m2p, self._r_home, self._a, self._c, self._b,
                      self._l1, self._l2, q_m, tp, tr, qs)
        out = np.zeros(4)
        self._tip_in_port(np.eye(4), self._port_r, self._port_t, out)

    # ------------------------------------------------------------------ helpers
    def hand_from_tip_mm(self, tip_in_port_mm: NDArray[np.float64]) -> NDArray[np.float64]:
        """Hand displacement (master mm, port axes) that maps to a trocar-tip position (port, mm)."""
        return (np.asarray(tip_in_port_mm, dtype=np.float64) - self._ref_tip_mm) / self.config.motion_scale

    def slave_target(self, hand_mm: NDArray[np.float64], roll_rad: float = 0.0) -> tuple[NDArray, NDArray, NDArray]:
        """Master joints and the mapped slave target for a hand position (checked helper, for tests).

        Returns
        -------
        q_master : ndarray, shape (6,)
        position_m : ndarray, shape (3,)
            Slave tool target, slave base frame.
        rotation : ndarray, shape (3, 3)
        """
        h = np.array(hand_mm, dtype=np.float64)
        if h.shape != (3,) or not np.all(np.isfinite(h)):
            raise ConfigError(f"hand_mm must be 3 finite numbers, found {hand_mm!r}")
        q_m = np.zeros(6)
        tp = np.zeros(3)
        tr = np.zeros((3, 3))
        qs = self._ready_q.copy()
        ok = self._master_chain(h, float(roll_rad), self._m_ref, self._m2p, self._r_home, self._a, self._c, self._b,
                           self._l1, self._l2, q_m, tp, tr, qs)
        if not ok:
            raise ConfigError(f"hand position {h.tolist()} mm is out of the master's reach")
        return q_m, tp, tr

    # ------------------------------------------------------------------ a trial
    def run_trial(
        self,
        participant: TeleoperatorParams,
        mode: FeedbackMode | str,
        rng: np.random.Generator,
        *,
        tissue: TissueParams | None = None,
        step_times_ns: list[int] | None = None,
    ) -> TrialResult:
        """Simulate one insertion by ``participant`` in condition ``mode``.

        Parameters
        ----------
        participant : TeleoperatorParams
        mode : FeedbackMode or {"NA", "HA", "PEDA"}
        rng : numpy.random.Generator
            Source of the trial's randomness, drawn in this order: the patient
            (unless ``tissue`` is given), then the operator's realisation
            (drift, tremor, phases).  The mode draws nothing: the same
            generator state gives the same patient and hand in every condition.
        tissue : TissueParams, optional
            The phantom's wall; drawn with :func:`telesurg.sim.sample_tissue` if omitted.
        step_times_ns : list, optional
            If given, the wall-clock duration of every tick (ns) is appended (benchmarks).

        Returns
        -------
        TrialResult

        Raises
        ------
        ConfigError
            On invalid arguments.
        """
        from telesurg.haptics import FeedbackMode

        try:
            mode = FeedbackMode(mode)
        except ValueError:
            raise ConfigError(f"mode must be one of {[m.value for m in FeedbackMode]}, found {mode!r}") from None
        if not isinstance(participant, TeleoperatorParams):
            raise ConfigError(f"participant must be a TeleoperatorParams, found {type(participant).__name__}")
        if not isinstance(rng, np.random.Generator):
            raise ConfigError(f"rng must be a numpy.random.Generator, found {type(rng).__name__}")
        if tissue is None:
            tissue = sample_tissue(rng)
        elif not isinstance(tissue, TissueParams):
            raise ConfigError(f"tissue must be a TissueParams, found {type(tissue).__name__}")
        cfg = self.config
        op = Teleoperator(participant, cfg.motion_scale)
        n_max = int(round(cfg.max_duration_s / cfg.dt_s))
        start_tip = np.array([0.0, 0.0, op.start_z_mm])
        h0 = self.hand_from_tip_mm(start_tip)
        op.reset(rng, cfg.dt_s, n_max, (float(h0[0]), float(h0[1]), float(h0[2])))
        wall = LayeredTissue(tissue)
        renderer = self.renderers[mode]
        renderer.reset()
        return self._loop(op, wall, renderer, mode, h0, n_max, step_times_ns)

    def _initial_q(self, h0: NDArray[np.float64]) -> NDArray[np.float64]:
        q_m, tp, tr = self.slave_target(h0)
        qs = self._ready_q.copy()
        qs[5:8] = q_m[3:6]
        q = self._ready_q.copy()
        for _ in range(20):
            res = self._ik_start.solve_unchecked(tp, tr, q, qs)
            q = res.q
            if res.converged:
                break
        return q

    def _loop(
        self,
        op: Teleoperator,
        wall: LayeredTissue,
        renderer: HapticRenderer,
        mode: FeedbackMode,
        h0: NDArray[np.float64],
        n_max: int,
        step_times_ns: list[int] | None,
    ) -> TrialResult:
        """The 1 kHz loop; locals only in the hot path."""
        import pinocchio as pin

        from telesurg.haptics._assistance import (
            FLAG_DEPTH_WALL,
            FLAG_DEVIATION_BAND,
            FLAG_FORCE_BAND,
            FLAG_FORCE_SATURATED,
            FLAG_PASSIVITY_FORCE,
            FLAG_PASSIVITY_TORQUE,
            FLAG_TORQUE_BAND,
            IN_ANGLE,
            IN_OMEGA,
            IN_POSITION,
            IN_VELOCITY,
            N_IN,
            N_OUT,
            OUT_FLAGS,
            OUT_FORCE,
        )

        if (IN_VELOCITY, IN_OMEGA, IN_POSITION, IN_ANGLE, N_IN) != (10, 13, 16, 19, 22):  # pragma: no cover
            raise RuntimeError("the renderer's input layout changed: update the tuple packed in ClosedLoop._loop")
        cfg = self.config
        dt = cfg.dt_s
        d_c = cfg.command_delay_steps
        d_f = cfg.feedback_delay_steps
        n_cmd = d_c + 1
        n_fb = d_f + 1
        # Hand and its impedance.
        k_lat, k_ax = op.hand_stiffness_N_per_mm
        b_lat, b_ax = op.hand_damping_N_s_per_mm
        cgain = 1000.0 * dt / op.mass_kg
        den_lat = 1.0 + cgain * b_lat
        den_ax = 1.0 + cgain * b_ax
        hx, hy, hz = float(h0[0]), float(h0[1]), float(h0[2])
        vx = vy = vz = 0.0
        # Kinematics buffers.
        h = np.array([hx, hy, hz])
        q_m = np.zeros(6)
        cmd_p = [np.zeros(3) for _ in range(n_cmd)]
        cmd_r = [np.zeros((3, 3)) for _ in range(n_cmd)]
        cmd_q = [self._ready_q.copy() for _ in range(n_cmd)]
        mchain = self._master_chain
        m_ref, m2p, r_home, a_map, c_map, b_map = self._m_ref, self._m2p, self._r_home, self._a, self._c, self._b
        l1, l2 = self._l1, self._l2
        for i in range(n_cmd):
            mchain(h, 0.0, m_ref, m2p, r_home, a_map, c_map, b_map, l1, l2, q_m, cmd_p[i], cmd_r[i], cmd_q[i])
        q = self._initial_q(h0)
        solve = self.ik.solve_unchecked
        pm, pd, fid = self._pin_model, self._pin_data, self._tool_id
        fk = pin.forwardKinematics
        upd = pin.updateFramePlacement
        tip = np.zeros(4)
        tip_kernel = self._tip_in_port
        port_r, port_t = self._port_r, self._port_t
        fk(pm, pd, q)
        tip_kernel(upd(pm, pd, fid).homogeneous, port_r, port_t, tip)
        roll_prev = float(tip[3])
        # Tissue and feedback ring (slave state as received by the master).
        tstep = wall.step_unchecked
        tip_x, tip_y, tip_z, _ = tip.tolist()
        fb: list[tuple[float, ...]] = [(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, tip_z, 0.0, 0.0, 0.0)] * n_fb
        inp = np.zeros(N_IN)
        out = np.zeros(N_OUT)
        render = renderer.render_into
        po = renderer._po
        op_step = op.step_unchecked
        t_contact = math.inf
        t_through = math.inf
        entry_x = entry_y = math.nan
        rec: list[tuple[float, ...]] = []
        append = rec.append
        clock = time.perf_counter_ns
        timing = step_times_ns is not None
        n_assist = n_sat = n_pc = n_reach = n_ik = 0
        assist_mask = FLAG_DEPTH_WALL | FLAG_DEVIATION_BAND | FLAG_FORCE_BAND | FLAG_TORQUE_BAND
        pc_mask = FLAG_PASSIVITY_FORCE | FLAG_PASSIVITY_TORQUE
        fx = fy = fz = tx = ty = tz = 0.0
        roll = roll_rate = 0.0
        k = 0
        for k in range(n_max):
            t0 = clock() if timing else 0
            t = k * dt
            # ---------------- master: render the received slave state
            inp[:] = (*(fb[(k - d_f) % n_fb] if k >= d_f else fb[0]), vx, vy, vz, 0.0, 0.0, roll_rate,
                      hx, hy, hz, 0.0, 0.0, roll)
            render(inp, out)
            f_hx, f_hy, f_hz = out[OUT_FORCE : OUT_FORCE + 3].tolist()
            flags = int(out[OUT_FLAGS])
            if flags:
                if flags & assist_mask:
                    n_assist += 1
                if flags & FLAG_FORCE_SATURATED:
                    n_sat += 1
                if flags & pc_mask:
                    n_pc += 1
            # ---------------- operator and hand
            xr, yr, zr, vzr, roll, roll_rate = op_step(
                t, f_hx, f_hy, f_hz, tip_x, tip_y, entry_x, entry_y, t_contact, t_through, hz
            )
            vx = (vx + cgain * (k_lat * (xr - hx) + f_hx)) / den_lat
            vy = (vy + cgain * (k_lat * (yr - hy) + f_hy)) / den_lat
            vz = (vz + cgain * (k_ax * (zr - hz) + b_ax * vzr + f_hz)) / den_ax
            hx += dt * vx
            hy += dt * vy
            hz += dt * vz
            h[:] = (hx, hy, hz)
            ic = k % n_cmd
            if not mchain(h, roll, m_ref, m2p, r_home, a_map, c_map, b_map, l1, l2, q_m, cmd_p[ic], cmd_r[ic],
                          cmd_q[ic]):
                n_reach += 1
            # ---------------- slave: the command sent d_c ticks ago
            jc = (k - d_c) % n_cmd
            ik_res = solve(cmd_p[jc], cmd_r[jc], q, cmd_q[jc])
            q = ik_res.q
            if not ik_res.converged:
                n_ik += 1
            fk(pm, pd, q)
            tip_kernel(upd(pm, pd, fid).homogeneous, port_r, port_t, tip)
            tip_x, tip_y, tip_z, tip_roll = tip.tolist()
            droll = tip_roll - roll_prev
            if droll > math.pi:
                droll -= 2.0 * math.pi
            elif droll < -math.pi:
                droll += 2.0 * math.pi
            roll_prev = tip_roll
            fx, fy, fz, tx, ty, tz = tstep(tip_x, tip_y, tip_z, droll / dt, dt)
            if t_contact == math.inf and wall.contact_time_s is not None:
                t_contact = t
                entry_x, entry_y = wall.entry_point_mm  # type: ignore[misc]
            if t_through == math.inf and wall.penetrated:
                t_through = t
            if entry_x == entry_x:
                fb[k % n_fb] = (fx, fy, fz, tx, ty, tz, tip_z, tip_x - entry_x, tip_y - entry_y,
                                1.0 if tip_z > 0.0 else 0.0)
            else:
                fb[k % n_fb] = (fx, fy, fz, tx, ty, tz, tip_z, 0.0, 0.0, 0.0)
            append((t + dt, tip_x, tip_y, tip_z, fx, fy, fz, tx, ty, tz, f_hx, f_hy, f_hz, hx, hy, hz,
                    float(flags), po[0]))
            if timing:
                step_times_ns.append(clock() - t0)  # type: ignore[union-attr]
            if op.done:
                break
        n_ticks = len(rec)
        data = np.asarray(rec, dtype=np.float64)
        return self._result(data, wall, op, renderer, mode, (n_assist, n_sat, n_pc, n_reach, n_ik), n_ticks,
                            t_through)

    def _result(
        self,
        data: NDArray[np.float64],
        wall: LayeredTissue,
        op: Teleoperator,
        renderer: HapticRenderer,
        mode: FeedbackMode,
        counts: tuple[int, int, int, int, int],
        n_ticks: int,
        t_through: float,
    ) -> TrialResult:
        n_assist, n_sat, n_pc, n_reach, n_ik = counts
        tip = data[:, 1:4]
        force = data[:, 4:7]
        pd_mm = float(np.max(tip[:, 2]))
        pf = float(np.max(np.linalg.norm(force, axis=1)))
        dv = 0.0
        entry = wall.entry_point_mm
        if entry is not None:
            inside = tip[:, 2] > 0.0
            if np.any(inside):
                lo, hi = self.model.depth_range_mm_
                z = np.clip(tip[inside, 2], lo, hi)
                mean_dev, _ = self.model.predict(z, "deviation")
                lat = tip[inside, :2] - np.asarray(entry)[None, :] - mean_dev
                dv = float(np.max(np.linalg.norm(lat, axis=1)))
        last = len(wall.params.layers) - 1
        bt = [e for e in wall.punctures if e.layer == last]
        return TrialResult(
            mode=mode,
            penetration_depth_mm=pd_mm,
            peak_force_N=pf,
            deviation_mm=dv,
            completed=bool(wall.penetrated),
            finished=bool(op.done),
            breakthrough_depth_mm=float(bt[0].depth_mm) if bt else math.nan,
            breakthrough_time_s=float(t_through) if math.isfinite(t_through) else math.nan,
            arrest_time_s=math.nan if op.arrest_time_s is None else float(op.arrest_time_s),
            arrest_cue=op.arrest_cue or "none",
            duration_s=float(data[-1, 0]) if n_ticks else 0.0,
            punctures=wall.punctures,
            pops_felt=int(op.pops_felt),
            assistance_fraction=n_assist / max(n_ticks, 1),
            saturated_fraction=n_sat / max(n_ticks, 1),
            passivity_fraction=n_pc / max(n_ticks, 1),
            master_unreachable_fraction=n_reach / max(n_ticks, 1),
            ik_unconverged_fraction=n_ik / max(n_ticks, 1),
            energy_J=renderer.energy_J,
            dissipated_J=renderer.dissipated_J,
            trace=np.ascontiguousarray(data[:: self.config.trace_every]),
        )
