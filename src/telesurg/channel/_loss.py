"""Loss models: Bernoulli, Gilbert-Elliott (two-state Markov) and timed outages.

Each packet ``i`` owns two uniforms, ``u_state[i]`` and ``u_deliver[i]`` (see
``_plan``).  The rules below are written once for a whole array (offline) and
once for one packet (online); both use the same comparisons on the same numbers,
so they agree exactly.

Bernoulli(p)
    packet ``i`` is lost iff ``u_deliver[i] < p``.
Gilbert-Elliott(p, r, k, h)
    state of packet 0 is *bad* iff ``u_state[0] < p / (p + r)`` (the stationary
    probability; *good* when ``p + r == 0``).  For ``i >= 1``: from good, bad iff
    ``u_state[i] < p``; from bad, still bad iff ``u_state[i] < 1 - r``.  Packet
    ``i`` is delivered iff ``u_deliver[i] < k`` (good) or ``< h`` (bad).
Outage(start_s, duration_s)
    every packet sent in ``[start_s, start_s + duration_s)`` (1 ns tolerance at
    both ends) is lost, whatever the other models say.

Because the uniforms do not depend on the configuration, configurations share
random numbers: with the same generator seed the packets lost at p = 0.1 are a
subset of those lost at p = 0.2 (common random numbers for paired comparisons).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from telesurg._validation import check_mapping, non_negative, positive, probability
from telesurg._validation import real as as_real
from telesurg.errors import ConfigError

from ._time import TIME_TOL_S

__all__ = ["BernoulliLoss", "GilbertElliottLoss", "LossModel", "Outage"]


@dataclass(frozen=True)
class BernoulliLoss:
    """Independent loss: each packet is lost with probability ``p``.

    Parameters
    ----------
    p : float
        Loss probability per packet, in [0, 1].
    """

    p: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "p", probability("BernoulliLoss", "p", self.p))

    @property
    def loss_rate(self) -> float:
        """Expected fraction of packets lost (= ``p``)."""
        return self.p

    def to_dict(self) -> dict[str, object]:
        """JSON-ready dict, ``{"model": "bernoulli", "p": p}``."""
        return {"model": "bernoulli", "p": self.p}


@dataclass(frozen=True)
class GilbertElliottLoss:
    """Bursty loss: a two-state (good/bad) Markov chain stepped once per packet.

    Parameters
    ----------
    p : float
        P(good -> bad) per packet, in [0, 1].
    r : float
        P(bad -> good) per packet, in [0, 1]; the mean stay in the bad state is
        ``1 / r`` packets.
    k : float, default 1.0
        P(deliver | good).
    h : float, default 0.0
        P(deliver | bad).

    Notes
    -----
    With ``k = 1, h = 0`` (simple Gilbert) every loss is a bad-state loss, bursts
    are geometric with mean ``1 / r`` and the stationary loss rate is
    ``p / (p + r)``.  Build that case from an overall rate and a mean burst with
    :meth:`from_loss_and_burst`.

    Examples
    --------
    >>> ge = GilbertElliottLoss.from_loss_and_burst(0.1, burst_ms=50.0)
    >>> round(ge.r, 6), round(ge.p, 6), round(ge.loss_rate, 6)
    (0.02, 0.002222, 0.1)
    """

    p: float
    r: float
    k: float = 1.0
    h: float = 0.0

    def __post_init__(self) -> None:
        for name in ("p", "r", "k", "h"):
            value = probability("GilbertElliottLoss", name, getattr(self, name))
            object.__setattr__(self, name, value)

    @classmethod
    def from_loss_and_burst(
        cls,
        loss_rate: float,
        *,
        burst_packets: float | None = None,
        burst_ms: float | None = None,
        period_s: float = 1e-3,
    ) -> GilbertElliottLoss:
        """Simple Gilbert model (k = 1, h = 0) from an overall rate and a mean burst.

        Parameters
        ----------
        loss_rate : float
            Stationary fraction of packets lost, in [0, 1).
        burst_packets : float, optional
            Mean burst length in packets, >= 1.  Give this or ``burst_ms``.
        burst_ms : float, optional
            Mean burst length in milliseconds at the packet period ``period_s``.
        period_s : float, default 1e-3
            Packet period (1 kHz), used only with ``burst_ms``.

        Returns
        -------
        GilbertElliottLoss
            ``r = 1 / burst``, ``p = loss_rate * r / (1 - loss_rate)``.

        Raises
        ------
        ConfigError
            If neither or both burst lengths are given, the burst is shorter than
            one packet, or the rate cannot be reached with that burst (a mean
            burst of ``b`` packets allows at most ``b / (b + 1)``).
        """
        owner = "GilbertElliottLoss.from_loss_and_burst"
        if (burst_packets is None) == (burst_ms is None):
            raise ConfigError(
                f"{owner}: give exactly one of burst_packets or burst_ms, got "
                f"burst_packets={burst_packets!r}, burst_ms={burst_ms!r}"
            )
        rate = probability(owner, "loss_rate", loss_rate)
        if rate >= 1.0:
            raise ConfigError(f"{owner}: loss_rate must be < 1 for a bursty channel, got {rate!r}")
        if burst_ms is not None:
            period = positive(owner, "period_s", period_s)
            ms = positive(owner, "burst_ms", burst_ms)
            burst = ms / (period * 1e3)
            what = f"burst_ms={ms!r} ({burst:g} packets at period_s={period!r})"
        else:
            burst = as_real(owner, "burst_packets", burst_packets)
            what = f"burst_packets={burst!r}"
        if burst < 1.0:
            raise ConfigError(f"{owner}: the mean burst must be at least 1 packet, got {what}")
        r = 1.0 / burst
        p = rate * r / (1.0 - rate)
        if p > 1.0:
            raise ConfigError(
                f"{owner}: loss_rate={rate!r} with a mean burst of {burst:g} packets needs "
                f"p = {p:.4g} > 1; a mean burst of b packets allows a loss rate of at most "
                f"b/(b+1) = {burst / (burst + 1):.4g}"
            )
        return cls(p=p, r=r, k=1.0, h=0.0)

    @property
    def stationary_bad(self) -> float:
        """Stationary probability of the bad state, ``p / (p + r)`` (0 if ``p + r == 0``)."""
        total = self.p + self.r
        return self.p / total if total > 0.0 else 0.0

    @property
    def loss_rate(self) -> float:
        """Expected fraction of packets lost in the stationary regime."""
        bad = self.stationary_bad
        return bad * (1.0 - self.h) + (1.0 - bad) * (1.0 - self.k)

    @property
    def mean_burst_packets(self) -> float:
        """Mean stay in the bad state, ``1 / r`` packets (the mean loss burst if k=1, h=0)."""
        return 1.0 / self.r if self.r > 0.0 else math.inf

    def to_dict(self) -> dict[str, object]:
        """JSON-ready dict, ``{"model": "gilbert_elliott", "p", "r", "k", "h"}``."""
        return {"model": "gilbert_elliott", "p": self.p, "r": self.r, "k": self.k, "h": self.h}


LossModel = BernoulliLoss | GilbertElliottLoss
"""A random loss model (outages are configured separately)."""


@dataclass(frozen=True)
class Outage:
    """A timed outage: nothing sent in ``[start_s, start_s + duration_s)`` is delivered.

    Parameters
    ----------
    start_s : float
        Start, seconds on the send clock, >= 0.
    duration_s : float
        Length, seconds, > 0.
    """

    start_s: float
    duration_s: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "start_s", non_negative("Outage", "start_s", self.start_s))
        object.__setattr__(self, "duration_s", positive("Outage", "duration_s", self.duration_s))

    @property
    def window_s(self) -> tuple[float, float]:
        """Half-open send-time window ``(lo, hi)`` tested as ``lo <= t < hi`` (1 ns tolerance)."""
        return (self.start_s - TIME_TOL_S, self.start_s + self.duration_s - TIME_TOL_S)

    def to_dict(self) -> dict[str, float]:
        """JSON-ready dict ``{"start_s", "duration_s"}``."""
        return {"start_s": self.start_s, "duration_s": self.duration_s}


def loss_from_dict(data: object) -> LossModel | None:
    """Inverse of ``to_dict`` of the loss models (``None`` stays ``None``)."""
    if data is None:
        return None
    owner = "channel config 'loss'"
    if not isinstance(data, Mapping) or "model" not in data:
        raise ConfigError(
            f"{owner}: expected null or a mapping with a 'model' key "
            f"('bernoulli' or 'gilbert_elliott'), got {data!r}"
        )
    model = data["model"]
    if model == "bernoulli":
        check_mapping(owner, data, ("model", "p"))
        if "p" not in data:
            raise ConfigError(f"{owner}: bernoulli loss needs 'p'")
        return BernoulliLoss(p=data["p"])  # type: ignore[arg-type]
    if model == "gilbert_elliott":
        check_mapping(owner, data, ("model", "p", "r", "k", "h"))
        missing = [key for key in ("p", "r") if key not in data]
        if missing:
            raise ConfigError(f"{owner}: gilbert_elliott loss needs {missing}")
        kwargs = {key: data[key] for key in ("p", "r", "k", "h") if key in data}
        return GilbertElliottLoss(**kwargs)  # type: ignore[arg-type]
    raise ConfigError(f"{owner}: model must be 'bernoulli' or 'gilbert_elliott', got {model!r}")


def outages_from(value: object) -> tuple[Outage, ...]:
    """Normalise outages given as ``Outage``, ``(start_s, duration_s)`` pairs or dicts."""
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise ConfigError(
            f"ChannelConfig: outages must be a sequence of (start_s, duration_s), got {value!r}"
        )
    out = []
    for i, item in enumerate(value):
        if isinstance(item, Outage):
            out.append(item)
        elif isinstance(item, Mapping):
            check_mapping(f"ChannelConfig: outage {i}", item, ("start_s", "duration_s"))
            if set(item) != {"start_s", "duration_s"}:
                raise ConfigError(f"ChannelConfig: outage {i} needs start_s and duration_s")
            out.append(Outage(item["start_s"], item["duration_s"]))  # type: ignore[arg-type]
        elif isinstance(item, Sequence) and not isinstance(item, (str, bytes)) and len(item) == 2:
            out.append(Outage(item[0], item[1]))
        else:
            raise ConfigError(
                f"ChannelConfig: outage {i} must be (start_s, duration_s), got {item!r}"
            )
    return tuple(out)


# --- kernels (unchecked; the faces validate once) -------------------------------------


def ge_bad_states(u_state: np.ndarray, loss: GilbertElliottLoss) -> np.ndarray:
    """Bad-state flags of a whole Gilbert-Elliott chain, vectorised.

    Each step is a *set bad* (``u < min(p, 1-r)``), *set good* (``u >= max(p, 1-r)``),
    *toggle* (``1-r <= u < p``, only when p + r > 1) or *hold* (otherwise).  These
    regions reproduce the per-packet rule exactly, so the state after step ``i`` is
    the value of the last set (packet 0 is always a set, to its initial state) XOR
    the parity of toggles since.
    """
    n = u_state.shape[0]
    if n == 0:
        return np.zeros(0, dtype=bool)
    p, one_minus_r = loss.p, 1.0 - loss.r
    set_bad = u_state < min(p, one_minus_r)
    set_good = u_state >= max(p, one_minus_r)
    toggle = (u_state >= one_minus_r) & (u_state < p)
    set_bad[0] = u_state[0] < loss.stationary_bad
    set_good[0] = not set_bad[0]
    toggle[0] = False
    is_set = set_bad | set_good
    idx = np.arange(n)
    last_set = np.maximum.accumulate(np.where(is_set, idx, 0))
    n_toggles = np.cumsum(toggle)
    flips = (n_toggles - n_toggles[last_set]) % 2 == 1
    return set_bad[last_set] ^ flips


def ge_next_bad(bad: bool, u: float, loss: GilbertElliottLoss) -> bool:
    """One Gilbert-Elliott step (online face)."""
    return u < (1.0 - loss.r) if bad else u < loss.p


def outage_mask(send_time_s: np.ndarray, outages: Sequence[Outage]) -> np.ndarray:
    """Flags of the packets sent inside any outage window."""
    mask = np.zeros(send_time_s.shape, dtype=bool)
    for outage in outages:
        lo, hi = outage.window_s
        mask |= (send_time_s >= lo) & (send_time_s < hi)
    return mask


def in_outage(send_time_s: float, outages: Sequence[Outage]) -> bool:
    """Whether one send time falls inside any outage window."""
    for outage in outages:
        lo, hi = outage.window_s
        if lo <= send_time_s < hi:
            return True
    return False
