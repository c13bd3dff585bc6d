"""Transmission errors: a delivered packet whose payload is corrupted and not caught.

A delivered packet is corrupted iff its uniform ``u_corrupt < rate``, so ``rate``
is the expected fraction of *delivered* packets that are corrupted.  Exactly one
field is corrupted, chosen uniformly (``floor(u_field * n_fields)``), in one of
two modes:

``"bitflip"``
    One uniformly chosen bit (``floor(u_bit * 32)``, bit 0 = least significant
    mantissa bit, 23-30 exponent, 31 sign) of the field's float32 wire encoding
    is flipped; the received value is that float32 decoded back to float64.  Sign
    flips occur with probability 1/32, exponent flips 8/32, so huge values
    (x * 2**16 and more), tiny values, NaN and Inf happen: NaN/Inf arise when the
    flip makes the exponent all ones, e.g. bit 30 of any value with
    1 <= |x| < 2 (NaN, or Inf when its mantissa is zero, e.g. 1.0).  Only the
    corrupted field is rounded to float32; the others pass through unchanged
    (the channel does not model the codec's quantisation).  A signalling NaN
    becomes a quiet NaN in float64.
``"noise"``
    A gross additive error on the field: ``x + s * m * scale[field]`` with sign
    ``s = +1`` if ``u_sign < 0.5`` else ``-1`` and magnitude
    ``m = noise_lo + (noise_hi - noise_lo) * u_mag``, uniform in
    ``[noise_lo, noise_hi]``.  Defaults: ``noise_lo = 10``, ``noise_hi = 50``,
    ``noise_scale = 1`` -- errors of 10-50 field units: 10-50 mm on a position
    stream in mm, 10-50 N on a force in N.  Give ``noise_scale`` per field for
    mixed units, e.g. ``(1, 1, 1, 0.1, 0.1, 0.1)`` for a wrench in N and N m
    (1-5 N m on torques).

Draws are consumed whether or not a packet is corrupted (common random numbers).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from numbers import Real

import numpy as np

from telesurg._validation import check_mapping, choice, non_negative, probability
from telesurg.errors import ConfigError

__all__ = ["Corruption"]

ERROR_MODES = ("bitflip", "noise")


@dataclass(frozen=True)
class Corruption:
    """Transmission-error settings (see the module notes for the exact model).

    Parameters
    ----------
    rate : float, default 0.0
        Fraction of delivered packets corrupted, in [0, 1].
    mode : {"bitflip", "noise"}, default "bitflip"
        How the one corrupted field is changed.
    noise_scale : float or tuple of float, default 1.0
        Per-field scale of the ``"noise"`` error, in the field's units (one
        value for all fields, or one per field; >= 0).
    noise_lo, noise_hi : float, default 10.0 and 50.0
        The ``"noise"`` magnitude is uniform in ``[noise_lo, noise_hi] * scale``.
    """

    rate: float = 0.0
    mode: str = "bitflip"
    noise_scale: float | tuple[float, ...] = 1.0
    noise_lo: float = 10.0
    noise_hi: float = 50.0

    def __post_init__(self) -> None:
        owner = "Corruption"
        object.__setattr__(self, "rate", probability(owner, "rate", self.rate))
        choice(owner, "mode", self.mode, ERROR_MODES)
        lo = non_negative(owner, "noise_lo", self.noise_lo)
        hi = non_negative(owner, "noise_hi", self.noise_hi)
        if hi < lo:
            raise ConfigError(f"{owner}: noise_hi must be >= noise_lo, got noise_lo={lo!r}, "
                              f"noise_hi={hi!r}")
        object.__setattr__(self, "noise_lo", lo)
        object.__setattr__(self, "noise_hi", hi)
        scale = self.noise_scale
        if isinstance(scale, Real) and not isinstance(scale, bool):
            object.__setattr__(self, "noise_scale", non_negative(owner, "noise_scale", scale))
        elif isinstance(scale, Sequence | np.ndarray) and not isinstance(scale, str):
            values = tuple(
                non_negative(owner, f"noise_scale[{i}]", v) for i, v in enumerate(scale)
            )
            if not values:
                raise ConfigError(f"{owner}: noise_scale must not be empty")
            object.__setattr__(self, "noise_scale", values)
        else:
            raise ConfigError(
                f"{owner}: noise_scale must be a number or a sequence of numbers (one per "
                f"field), got {scale!r}"
            )

    def scale_for(self, n_fields: int) -> np.ndarray:
        """Per-field noise scale, shape (n_fields,); ConfigError if the length disagrees."""
        if isinstance(self.noise_scale, tuple):
            if len(self.noise_scale) != n_fields:
                raise ConfigError(
                    f"Corruption: noise_scale has {len(self.noise_scale)} values but the "
                    f"payload has {n_fields} fields"
                )
            return np.asarray(self.noise_scale, dtype=np.float64)
        return np.full(n_fields, float(self.noise_scale))

    def to_dict(self) -> dict[str, object]:
        """JSON-ready dict of the settings."""
        scale = list(self.noise_scale) if isinstance(self.noise_scale, tuple) else self.noise_scale
        return {"rate": self.rate, "mode": self.mode, "noise_scale": scale,
                "noise_lo": self.noise_lo, "noise_hi": self.noise_hi}

    @classmethod
    def from_dict(cls, data: object) -> Corruption:
        """Inverse of :meth:`to_dict`; missing keys take their defaults."""
        mapping: Mapping[str, object] = check_mapping(
            "channel config 'corruption'", data,
            ("rate", "mode", "noise_scale", "noise_lo", "noise_hi"),
        )
        kwargs = dict(mapping)
        if isinstance(kwargs.get("noise_scale"), list):
            kwargs["noise_scale"] = tuple(kwargs["noise_scale"])  # type: ignore[arg-type]
        return cls(**kwargs)  # type: ignore[arg-type]


# --- kernels (unchecked) ---------------------------------------------------------------


def flip_float32_bits(values: np.ndarray, bits: np.ndarray) -> np.ndarray:
    """Flip bit ``bits[j]`` of the float32 encoding of ``values[j]``; return float64.

    Values beyond the float32 range encode as +-Inf before the flip.
    """
    with np.errstate(over="ignore", invalid="ignore"):
        wire = np.asarray(values, dtype=np.float64).astype(np.float32)
        word = wire.view(np.uint32) ^ (np.uint32(1) << bits.astype(np.uint32))
        return word.view(np.float32).astype(np.float64)


def signed_magnitude(u_sign: np.ndarray, u_mag: np.ndarray, corruption: Corruption) -> np.ndarray:
    """Signed ``"noise"`` magnitude ``s * m`` per packet, before the field scale."""
    magnitude = corruption.noise_lo + (corruption.noise_hi - corruption.noise_lo) * u_mag
    return np.where(u_sign < 0.5, magnitude, -magnitude)
