"""Patient population: the layered abdominal wall's parameters and their distributions.

See :mod:`telesurg.sim._tissue` for the mechanics these parameters feed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from telesurg._validation import non_negative, positive
from telesurg.errors import ConfigError

__all__ = ["LAYER_NAMES", "LayerParams", "TissueParams", "sample_tissue"]

#: Layer names, skin first.
LAYER_NAMES: tuple[str, ...] = (
    "skin_subcutis",
    "anterior_fascia",
    "muscle",
    "posterior_fascia_peritoneum",
)


@dataclass(frozen=True)
class LayerParams:
    """Mechanical parameters of one layer of the abdominal wall.

    Parameters
    ----------
    name : str
        Layer name (one of :data:`LAYER_NAMES` for sampled patients).
    thickness_mm : float
        Undeformed thickness, mm (> 0).
    a1_N_per_mm : float
        Linear coefficient of the pre-puncture stiffness ``f = a1*d + a2*d**2``, N/mm (> 0).
    a2_N_per_mm2 : float
        Quadratic coefficient, N/mm^2 (>= 0).
    puncture_force_N : float
        Layer force at which the layer ruptures, N (> 0).
    cutting_force_N : float
        Force to cut through the layer once ruptured, N (>= 0).
    """

    name: str
    thickness_mm: float
    a1_N_per_mm: float
    a2_N_per_mm2: float
    puncture_force_N: float
    cutting_force_N: float

    def puncture_indentation_mm(self) -> float:
        """Local indentation at which the layer ruptures, mm."""
        return _inv_quadratic(self.puncture_force_N, self.a1_N_per_mm, self.a2_N_per_mm2)


@dataclass(frozen=True)
class TissueParams:
    """One patient's abdominal wall (see :func:`sample_tissue` for the population).

    Parameters
    ----------
    layers : tuple of LayerParams
        Layers from the skin inwards.
    tent_k1_N_per_mm : float
        Linear coefficient of the wall's tenting spring ``F = k1*w + k2*w*|w|``, N/mm.
    tent_k2_N_per_mm2 : float
        Quadratic coefficient of the tenting spring, N/mm^2.
    friction_N_per_mm : float
        Coulomb shaft-friction capacity per millimetre of shaft in the wall, N/mm.
    presliding_mm : float
        Dahl pre-sliding length of the shaft friction, mm.
    lateral_stiffness_N_per_mm2 : float
        Lateral stiffness per millimetre of inserted shaft, N/mm per mm.
    twist_friction : float
        Dimensionless coefficient of the twisting friction torque.
    trocar_radius_mm : float, default 6.0
        Radius of the 12 mm trocar (paper, section 2.1), mm.
    twist_rate_eps_rad_per_s : float, default 0.3
        Rate scale of the ``tanh`` regularisation of the twisting friction, rad/s.
    """

    layers: tuple[LayerParams, ...]
    tent_k1_N_per_mm: float
    tent_k2_N_per_mm2: float
    friction_N_per_mm: float
    presliding_mm: float
    lateral_stiffness_N_per_mm2: float
    twist_friction: float
    trocar_radius_mm: float = 6.0
    twist_rate_eps_rad_per_s: float = 0.3

    @property
    def thickness_mm(self) -> float:
        """Total undeformed wall thickness, mm."""
        return float(sum(layer.thickness_mm for layer in self.layers))

    def validate(self) -> None:
        """Check every value.

        Raises
        ------
        ConfigError
            Naming the first invalid field, with the value found.
        """
        if len(self.layers) < 1:
            raise ConfigError("TissueParams.layers must hold at least one layer, found none")
        for i, layer in enumerate(self.layers):
            if not isinstance(layer, LayerParams):
                raise ConfigError(f"layer {i} must be a LayerParams, found {type(layer).__name__}")
            check_fields(f"TissueParams: layer {i} ({layer.name})", layer,
                         ("thickness_mm", "a1_N_per_mm", "puncture_force_N"), ("a2_N_per_mm2", "cutting_force_N"))
        check_fields("TissueParams", self, ("tent_k1_N_per_mm", "presliding_mm", "trocar_radius_mm",
                                            "twist_rate_eps_rad_per_s"),
                     ("tent_k2_N_per_mm2", "friction_N_per_mm", "lateral_stiffness_N_per_mm2", "twist_friction"))


def check_fields(owner: str, obj: object, positive_fields: Sequence[str], non_negative_fields: Sequence[str]) -> None:
    """Each of ``obj``'s ``positive_fields`` a finite number > 0, each of ``non_negative_fields`` >= 0.

    Raises
    ------
    ConfigError
        Naming ``owner`` and the first invalid field, with the value found.
    """
    for name in positive_fields:
        positive(owner, name, getattr(obj, name))
    for name in non_negative_fields:
        non_negative(owner, name, getattr(obj, name))


def _inv_quadratic(f: float, a1: float, a2: float) -> float:
    """Positive root ``d`` of ``a1*d + a2*d**2 = f`` for ``f >= 0`` (stable form)."""
    return 2.0 * f / (a1 + math.sqrt(a1 * a1 + 4.0 * a2 * f))


def _truncated_normal(rng: np.random.Generator, mean: float, sd: float, lo: float, hi: float) -> float:
    """One draw of N(mean, sd^2) restricted to [lo, hi] by rejection."""
    for _ in range(1000):
        v = float(rng.normal(mean, sd))
        if lo <= v <= hi:
            return v
    return min(max(mean, lo), hi)  # pragma: no cover - needs a bound many sd inside the mean


#: Population of the abdominal wall: (mean, sd, lower, upper) of each layer's
#: (a1 N/mm, a2 N/mm^2, puncture N, cutting N); see :func:`sample_tissue`.
_LAYER_POPULATION: dict[str, tuple[tuple[float, float, float, float], ...]] = {
    "skin_subcutis": ((1.0, 0.15, 0.5, 2.0), (0.25, 0.05, 0.05, 0.6), (6.0, 1.5, 2.0, 12.0), (3.0, 0.7, 1.0, 6.0)),
    "anterior_fascia": ((4.0, 0.6, 2.0, 7.0), (3.0, 0.5, 1.0, 6.0), (38.0, 4.0, 26.0, 50.0), (9.0, 2.0, 4.0, 15.0)),
    "muscle": ((1.0, 0.2, 0.4, 2.0), (0.3, 0.08, 0.05, 0.8), (3.0, 1.0, 1.0, 7.0), (7.0, 1.5, 3.0, 12.0)),
    "posterior_fascia_peritoneum": (
        (3.0, 0.45, 1.5, 6.0),
        (2.6, 0.4, 1.0, 5.0),
        (52.0, 3.0, 41.0, 63.0),
        (3.0, 1.0, 0.5, 7.0),
    ),
}
#: Mean share of the wall thickness of each layer (Dirichlet mean).
_THICKNESS_SHARE: tuple[float, ...] = (0.46, 0.08, 0.39, 0.07)
_THICKNESS_CONCENTRATION = 80.0


def sample_tissue(rng: np.random.Generator) -> TissueParams:
    """Draw one patient's abdominal wall from the population.

    Each value is drawn independently: normals truncated to the bounds given,
    ``U(a, b)`` uniform.  The distributions are chosen to reproduce what the
    paper reports of its porcine data (wall 18-24 mm, 10 mmHg, peak forces
    59.6-73.1 N, 45 mm maximum depth) with the mechanics of the module
    docstring; magnitudes are checked against trocar-entry measurements
    (Tarnay, Glass & Munro 1999, Obstet Gynecol 94:83, 12 mm trocars in swine:
    mean entry force of pyramidal trocars 9.0 and 13.5 lb, i.e. 40 and 60 N).

    ===============================  ====================  ==========================================
    parameter                        distribution          source / reasoning
    ===============================  ====================  ==========================================
    wall thickness H                 U(18, 24) mm          paper, section 2.2
    layer shares of H                Dirichlet(80 * m),    anatomy of the porcine/human wall: thick
    (skin/subcutis, ant. fascia,     m = (.46, .08, .39,   subcutis, 1-2 mm anterior rectus sheath,
    muscle, post. fascia/perit.)     .07)                  6-10 mm muscle, 1-2 mm posterior sheath
    a1 / a2 skin_subcutis            1.0±.15 / .25±.05     Okamura 2004 form; skin pre-incised (standard
    puncture / cut skin_subcutis     6±1.5 N / 3±.7 N      technique), so only the fat resists
    a1 / a2 anterior fascia          4.0±.6 / 3.0±.5       ~3 mm local indentation at rupture
    puncture / cut anterior fascia   38±4 N / 9±2 N        first peak (paper, Fig. 2) below the second
    a1 / a2 muscle                   1.0±.2 / .30±.08      soft, splits: no visible peak (paper: 2 peaks)
    puncture / cut muscle            3±1 N / 7±1.5 N
    a1 / a2 post. fascia/perit.      3.0±.45 / 2.6±.4      ~4 mm local indentation at rupture
    puncture / cut post. fasc./per.  52±3 N / 3±1 N        peak = muscle cut + this + friction ~ 66±3.5 N,
                                                           inside the paper's 59.6-73.1 N
    tent k1 / k2                     2.0±.3 N/mm /         ~8.7 mm tenting at 66 N: final puncture at
                                     .65±.08 N/mm^2        ~28-37 mm, expert final depth 35-45 mm
    shaft friction mu                .35±.05 N/mm          ~7 N residual through a 21 mm wall, so the
                                                           final drop is 50-65 N (Fig. 2)
    Dahl pre-sliding                 .3±.05 mm             soft-tissue pre-sliding, fraction of a mm
    lateral stiffness                .05±.01 N/mm^2        ~1 N/mm through the whole wall
    twist friction                   .35±.05               tz ~ .1 N m at peak load (Nano25 range 3 N m)
    trocar radius                    6 mm (fixed)          paper: 12 mm pyramidal trocar
    ===============================  ====================  ==========================================

    Normal draws are truncated to physically sensible bounds (listed in the
    source as ``_LAYER_POPULATION``).

    Parameters
    ----------
    rng : numpy.random.Generator

    Returns
    -------
    TissueParams
    """
    total_mm = float(rng.uniform(18.0, 24.0))
    shares = rng.dirichlet(_THICKNESS_CONCENTRATION * np.asarray(_THICKNESS_SHARE))
    layers = []
    for name, share in zip(LAYER_NAMES, shares, strict=True):
        a1, a2, fp, fc = (_truncated_normal(rng, *spec) for spec in _LAYER_POPULATION[name])
        layers.append(LayerParams(name, total_mm * float(share), a1, a2, fp, fc))
    return TissueParams(
        layers=tuple(layers),
        tent_k1_N_per_mm=_truncated_normal(rng, 2.0, 0.3, 1.0, 3.5),
        tent_k2_N_per_mm2=_truncated_normal(rng, 0.65, 0.08, 0.4, 1.0),
        friction_N_per_mm=_truncated_normal(rng, 0.35, 0.05, 0.2, 0.55),
        presliding_mm=_truncated_normal(rng, 0.3, 0.05, 0.15, 0.5),
        lateral_stiffness_N_per_mm2=_truncated_normal(rng, 0.05, 0.01, 0.02, 0.1),
        twist_friction=_truncated_normal(rng, 0.35, 0.05, 0.2, 0.5),
    )
