"""One-way delay, jitter, explicit reordering and duplication.

Every delivered packet gets a one-way delay ``D + J`` (seconds):

``jitter="none"``
    ``J = 0``: every packet is shifted by exactly ``delay_s``.
``jitter="normal"``
    ``J = jitter_s * z``, ``z`` standard normal (Box-Muller from the packet's two
    jitter uniforms); the total ``D + J`` is clipped at 0 (a packet never arrives
    before it is sent), so with ``jitter_s`` much smaller than ``delay_s`` the
    mean delay is ``delay_s``.
``jitter="pareto"``
    ``J = jitter_s * ((1 - u)**(-1/alpha) - 1) >= 0``: Lomax (Pareto II, numpy's
    ``Generator.pareto`` convention) with shape ``alpha = pareto_shape`` and
    scale ``jitter_s``; heavy-tailed, mean ``jitter_s / (alpha - 1)`` for
    ``alpha > 1``.

Jitter larger than the packet period reorders packets by itself.  In addition,
with probability ``reorder_p`` a packet is held back by ``reorder_hold_s`` (so
the following packets overtake it), and with probability ``duplicate_p`` a
delivered packet is duplicated; the copy carries the same (possibly corrupted)
payload and an independent ``D + J`` draw (no hold).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from telesurg._validation import check_mapping, choice, non_negative, probability
from telesurg.errors import ConfigError

__all__ = ["Delay"]

JITTER_MODELS = ("none", "normal", "pareto")


@dataclass(frozen=True)
class Delay:
    """Delay, jitter, reordering and duplication settings (see the module notes).

    Parameters
    ----------
    delay_s : float, default 0.0
        Constant one-way delay D, seconds, >= 0.
    jitter : {"none", "normal", "pareto"}, default "none"
        Jitter distribution.
    jitter_s : float, default 0.0
        Standard deviation (normal) or scale (Pareto) of the jitter, seconds, >= 0.
    pareto_shape : float, default 3.0
        Shape alpha of the Pareto jitter, >= 0.1.
    reorder_p : float, default 0.0
        Probability that a packet is held back by ``reorder_hold_s``.
    reorder_hold_s : float, default 0.002
        Extra delay of a held-back packet, seconds, >= 0 (2 ms = 2 packets at 1 kHz).
    duplicate_p : float, default 0.0
        Probability that a delivered packet is duplicated.
    """

    delay_s: float = 0.0
    jitter: str = "none"
    jitter_s: float = 0.0
    pareto_shape: float = 3.0
    reorder_p: float = 0.0
    reorder_hold_s: float = 0.002
    duplicate_p: float = 0.0

    def __post_init__(self) -> None:
        owner = "Delay"
        choice(owner, "jitter", self.jitter, JITTER_MODELS)
        for name in ("delay_s", "jitter_s", "reorder_hold_s"):
            object.__setattr__(self, name, non_negative(owner, name, getattr(self, name)))
        for name in ("reorder_p", "duplicate_p"):
            object.__setattr__(self, name, probability(owner, name, getattr(self, name)))
        shape = non_negative(owner, "pareto_shape", self.pareto_shape)
        if shape < 0.1:
            raise ConfigError(
                f"{owner}: pareto_shape must be >= 0.1 (smaller shapes overflow float64 "
                f"delays), got {shape!r}"
            )
        object.__setattr__(self, "pareto_shape", shape)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready dict of the settings."""
        return {"delay_s": self.delay_s, "jitter": self.jitter, "jitter_s": self.jitter_s,
                "pareto_shape": self.pareto_shape, "reorder_p": self.reorder_p,
                "reorder_hold_s": self.reorder_hold_s, "duplicate_p": self.duplicate_p}

    @classmethod
    def from_dict(cls, data: object) -> Delay:
        """Inverse of :meth:`to_dict`; missing keys take their defaults."""
        mapping = check_mapping(
            "channel config 'delay'", data,
            ("delay_s", "jitter", "jitter_s", "pareto_shape", "reorder_p",
             "reorder_hold_s", "duplicate_p"),
        )
        return cls(**mapping)  # type: ignore[arg-type]


# --- kernels (unchecked) ---------------------------------------------------------------


def one_way_delay_s(u1: np.ndarray, u2: np.ndarray, delay: Delay) -> np.ndarray:
    """``D + J`` per packet from the packet's two jitter uniforms (seconds)."""
    if delay.jitter == "none" or delay.jitter_s == 0.0:
        return np.full(u1.shape, delay.delay_s)
    one_minus_u1 = 1.0 - u1  # in (0, 1]
    if delay.jitter == "normal":
        z = np.sqrt(-2.0 * np.log(one_minus_u1)) * np.cos(2.0 * np.pi * u2)
        return np.maximum(0.0, delay.delay_s + delay.jitter_s * z)
    with np.errstate(over="ignore"):
        lomax = one_minus_u1 ** (-1.0 / delay.pareto_shape) - 1.0
    return delay.delay_s + delay.jitter_s * lomax
