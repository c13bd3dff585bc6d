"""Operator technique: one dataclass and the expert and novice populations.

See :mod:`telesurg.sim._operator` for the hand model these parameters drive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from telesurg._validation import choice
from telesurg.sim._patient import check_fields

__all__ = ["OperatorParams", "sample_expert", "sample_novice", "sample_operator"]


@dataclass(frozen=True)
class OperatorParams:
    """One operator's technique for one insertion.

    Parameters
    ----------
    kind : str
        Label of the population drawn from (``"expert"``, ``"novice"`` or your own).
    start_height_mm : float
        Height of the tip above the skin at the start (state A), mm (> 0).
    approach_speed_mm_per_s : float
        Speed of the hand reference before skin contact, mm/s (> 0).
    press_speed_mm_per_s : float
        Mean speed of the hand reference while pressing, mm/s (> 0).
    hand_stiffness_N_per_mm : float
        Axial stiffness of the hand impedance, N/mm (> 0).
    hand_damping_ratio : float
        Damping of the hand impedance as a ratio of critical for the tool+hand mass (> 0).
    mass_kg : float
        Moving mass of tool and hand, kg (> 0).
    lateral_stiffness_N_per_mm : float
        Lateral stiffness of the hand holding the tool, N/mm (> 0).
    reaction_time_s : float
        Delay between a felt event (pop, loss of resistance) and the response, s (>= 0).
    pop_pause_s : float
        How long the operator stops advancing after feeling an intermediate pop, s (>= 0).
    twist_amplitude_rad : float
        Amplitude of the alternating wrist rotation, rad (>= 0).
    twist_frequency_hz : float
        Its frequency, Hz (> 0).
    drift_amplitude_mm : float
        Scale of the slow lateral drift of the hand; the drift stays within twice it, mm (>= 0).
    drift_frequency_hz : float
        Frequency of the main drift component, Hz (> 0).
    tremor_amplitude_mm : float
        Amplitude (sqrt(2) x RMS) of the physiological tremor on each axis, mm (>= 0).
    tremor_frequency_hz : float
        Centre frequency of the tremor, Hz (> 0).
    hesitation_amplitude : float
        Relative modulation of the pressing speed, ``v (1 + h sin(2 pi f t))``;
        above 1 the hand goes back and forth (>= 0).
    hesitation_frequency_hz : float
        Frequency of the hesitation, Hz (> 0).
    hold_s : float
        Hold after the arrest, s (>= 0).
    retraction_mm : float
        Retraction after the hold, mm (>= 0; 0 for none).
    retraction_speed_mm_per_s : float
        Speed of the retraction, mm/s (> 0).
    contact_threshold_N : float, default 0.5
        Axial force at which the operator feels the skin, N.
    pop_drop_N : float, default 8.0
        Least force drop felt as a pop, N (and at least 40 % of the peak).
    """

    kind: str
    start_height_mm: float
    approach_speed_mm_per_s: float
    press_speed_mm_per_s: float
    hand_stiffness_N_per_mm: float
    hand_damping_ratio: float
    mass_kg: float
    lateral_stiffness_N_per_mm: float
    reaction_time_s: float
    pop_pause_s: float
    twist_amplitude_rad: float
    twist_frequency_hz: float
    drift_amplitude_mm: float
    drift_frequency_hz: float
    tremor_amplitude_mm: float
    tremor_frequency_hz: float
    hesitation_amplitude: float
    hesitation_frequency_hz: float
    hold_s: float
    retraction_mm: float
    retraction_speed_mm_per_s: float
    contact_threshold_N: float = 0.5
    pop_drop_N: float = 8.0

    @property
    def hand_damping_N_s_per_mm(self) -> float:
        """Damping of the hand, ``2 zeta sqrt(k m)``, N s/mm."""
        return 2.0 * self.hand_damping_ratio * math.sqrt(self.hand_stiffness_N_per_mm * 1e3 * self.mass_kg) * 1e-3

    def validate(self) -> None:
        """Check every value.

        Raises
        ------
        ConfigError
            Naming the first invalid field, with the value found.
        """
        positive = (
            "start_height_mm",
            "approach_speed_mm_per_s",
            "press_speed_mm_per_s",
            "hand_stiffness_N_per_mm",
            "hand_damping_ratio",
            "mass_kg",
            "lateral_stiffness_N_per_mm",
            "twist_frequency_hz",
            "drift_frequency_hz",
            "tremor_frequency_hz",
            "hesitation_frequency_hz",
            "retraction_speed_mm_per_s",
            "contact_threshold_N",
            "pop_drop_N",
        )
        non_negative = (
            "reaction_time_s",
            "pop_pause_s",
            "twist_amplitude_rad",
            "drift_amplitude_mm",
            "tremor_amplitude_mm",
            "hesitation_amplitude",
            "hold_s",
            "retraction_mm",
        )
        check_fields("OperatorParams", self, positive, non_negative)


def sample_expert(rng: np.random.Generator) -> OperatorParams:
    """Draw an expert's technique (the default population).

    All draws uniform, ``U(a, b)``:

    ============================  ==============  ===============================================
    parameter                     expert          source / reasoning
    ============================  ==============  ===============================================
    start height                  U(10, 20) mm    state A above the skin (paper, Fig. 2)
    approach speed                U(8, 14) mm/s   free-air reach, ~1.5 s of baseline before contact
    press speed                   U(5, 8) mm/s    insertion of a few seconds (demos 5-12 s)
    hand stiffness                U(8, 12) N/mm   braced two-handed grip (the other hand steadies
                                                  the cannula); plunge ~ peak/k = 5-8 mm, so the
                                                  final depth stays within the paper's 45 mm
    damping ratio                 U(0.6, 0.9)     well-damped co-contracted arm
    tool + hand mass              U(0.3, 0.6) kg  brief
    lateral hand stiffness        U(2, 4) N/mm    arm endpoint stiffness, a few N/mm
    reaction time                 U(0.10, 0.15) s expert haptic reaction (brief: 100-150 ms)
    pause after a pop             U(0.1, 0.3) s
    twist amplitude / frequency   U(15, 35) deg / alternating twisting technique (brief: 1-2 Hz)
                                  U(1, 2) Hz
    drift scale / frequency       U(0.5, 1.5) mm  a few mm at most (brief)
                                  / U(.05, .2) Hz
    tremor amplitude / frequency  U(.05, .1) mm / physiological tremor
                                  U(8, 12) Hz
    hesitation                    0               experts advance steadily
    hold                          U(0.3, 0.8) s
    retraction                    0 or U(2, 4) mm half the demos back off a little (depth
                                  (p = 1/2) at    goes backwards)
                                  U(3, 6) mm/s
    ============================  ==============  ===============================================

    Parameters
    ----------
    rng : numpy.random.Generator

    Returns
    -------
    OperatorParams
    """
    return _sample("expert", rng)


def sample_novice(rng: np.random.Generator) -> OperatorParams:
    """Draw a novice's technique: slower, hesitant, wandering, late to react.

    ============================  ===================  ==========================================
    parameter                     novice               reasoning
    ============================  ===================  ==========================================
    start height                  U(10, 20) mm         as experts
    approach speed                U(5, 10) mm/s        more cautious
    press speed                   U(2.5, 4.5) mm/s     slower
    hesitation                    U(0.8, 1.6) at       pauses and small back-and-forth (> 1 goes
                                  U(0.3, 0.7) Hz       backwards part of each cycle)
    hand stiffness                U(3, 5) N/mm         unbraced grip: plunge ~ peak/k = 13-22 mm
                                                       (paper, Table 1: unassisted novices
                                                       reached 49.4 mm)
    damping ratio                 U(0.4, 0.7)
    tool + hand mass              U(0.3, 0.6) kg
    lateral hand stiffness        U(1, 2.5) N/mm
    reaction time                 U(0.20, 0.35) s      slower to recognise the entry
    pause after a pop             U(0.3, 0.8) s
    twist                         U(0, 15) deg at      little twisting
                                  U(0.5, 1.5) Hz
    drift scale                   U(8, 13) mm at       deviation up to 10-20 mm (paper, Table 1:
                                  U(.05, .2) Hz        18.5 mm unassisted)
    tremor                        U(.08, .15) mm at
                                  U(8, 12) Hz
    hold / retraction             U(0.3, 1.0) s /      as experts
                                  0 or U(2, 5) mm
    ============================  ===================  ==========================================

    Parameters
    ----------
    rng : numpy.random.Generator

    Returns
    -------
    OperatorParams
    """
    return _sample("novice", rng)


#: Each population's draws, in the order they are drawn: ``(low, high)`` of a ``U(low, high)``
#: draw, or a constant (no draw).  The twist amplitude is drawn in degrees; the retraction
#: only if the operator retracts (``p = 1/2``, drawn first).  See the tables of
#: :func:`sample_expert` and :func:`sample_novice`.
_POPULATIONS: dict[str, dict[str, tuple[float, float] | float]] = {
    "expert": {
        "start_height_mm": (10.0, 20.0),
        "approach_speed_mm_per_s": (8.0, 14.0),
        "press_speed_mm_per_s": (5.0, 8.0),
        "hand_stiffness_N_per_mm": (8.0, 12.0),
        "hand_damping_ratio": (0.6, 0.9),
        "mass_kg": (0.3, 0.6),
        "lateral_stiffness_N_per_mm": (2.0, 4.0),
        "reaction_time_s": (0.10, 0.15),
        "pop_pause_s": (0.1, 0.3),
        "twist_amplitude_rad": (15.0, 35.0),
        "twist_frequency_hz": (1.0, 2.0),
        "drift_amplitude_mm": (0.5, 1.5),
        "drift_frequency_hz": (0.05, 0.2),
        "tremor_amplitude_mm": (0.05, 0.1),
        "tremor_frequency_hz": (8.0, 12.0),
        "hesitation_amplitude": 0.0,
        "hesitation_frequency_hz": 0.5,
        "hold_s": (0.3, 0.8),
        "retraction_mm": (2.0, 4.0),
        "retraction_speed_mm_per_s": (3.0, 6.0),
    },
    "novice": {
        "start_height_mm": (10.0, 20.0),
        "approach_speed_mm_per_s": (5.0, 10.0),
        "press_speed_mm_per_s": (2.5, 4.5),
        "hand_stiffness_N_per_mm": (3.0, 5.0),
        "hand_damping_ratio": (0.4, 0.7),
        "mass_kg": (0.3, 0.6),
        "lateral_stiffness_N_per_mm": (1.0, 2.5),
        "reaction_time_s": (0.20, 0.35),
        "pop_pause_s": (0.3, 0.8),
        "twist_amplitude_rad": (0.0, 15.0),
        "twist_frequency_hz": (0.5, 1.5),
        "drift_amplitude_mm": (8.0, 13.0),
        "drift_frequency_hz": (0.05, 0.2),
        "tremor_amplitude_mm": (0.08, 0.15),
        "tremor_frequency_hz": (8.0, 12.0),
        "hesitation_amplitude": (0.8, 1.6),
        "hesitation_frequency_hz": (0.3, 0.7),
        "hold_s": (0.3, 1.0),
        "retraction_mm": (2.0, 5.0),
        "retraction_speed_mm_per_s": (3.0, 6.0),
    },
}


def _sample(kind: str, rng: np.random.Generator) -> OperatorParams:
    """One technique of population ``kind`` (:data:`_POPULATIONS`), drawing in the table's order."""
    u = rng.uniform
    retract = bool(rng.random() < 0.5)
    values: dict[str, float] = {}
    for name, spec in _POPULATIONS[kind].items():
        if not isinstance(spec, tuple):
            values[name] = spec
        elif name == "retraction_mm" and not retract:
            values[name] = 0.0
        elif name == "twist_amplitude_rad":
            values[name] = math.radians(float(u(*spec)))
        else:
            values[name] = float(u(*spec))
    return OperatorParams(kind=kind, **values)  # type: ignore[arg-type]


_SAMPLERS = {"expert": sample_expert, "novice": sample_novice}


def _check_kind(kind: object) -> str:
    return choice("", "operator", kind, sorted(_SAMPLERS))


def sample_operator(kind: str, rng: np.random.Generator) -> OperatorParams:
    """Draw from the named population (``"expert"`` or ``"novice"``).

    Raises
    ------
    ConfigError
        For an unknown ``kind``.
    """
    return _SAMPLERS[_check_kind(kind)](rng)
