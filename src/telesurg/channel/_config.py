"""``ChannelConfig``: the whole impairment, seed-free and JSON round-trippable."""

from __future__ import annotations

from dataclasses import dataclass, field

from telesurg._validation import check_mapping, choice, positive
from telesurg.errors import ConfigError

from ._corrupt import Corruption
from ._delay import Delay
from ._loss import (
    BernoulliLoss,
    GilbertElliottLoss,
    LossModel,
    Outage,
    loss_from_dict,
    outages_from,
)

__all__ = ["ChannelConfig"]

STALE_POLICIES = ("drop", "deliver")


@dataclass(frozen=True)
class ChannelConfig:
    """Configuration of one impaired direction of the link (no randomness inside).

    Randomness comes from the ``rng`` given to :func:`impair` or
    :class:`ImpairmentProxy`; the configuration is validated when built.

    Parameters
    ----------
    loss : BernoulliLoss or GilbertElliottLoss or None, default None
        Random loss model; ``None`` loses nothing at random.
    outages : sequence of Outage or (start_s, duration_s), default ()
        Timed outages (send clock, seconds); normalised to a tuple of ``Outage``.
    corruption : Corruption, default no corruption
        Transmission errors on delivered packets.
    delay : Delay, default no delay
        One-way delay, jitter, reordering and duplication.
    period_s : float, default 1e-3
        Packet period and receive-tick period (1 kHz), seconds, > 0.
    stale_policy : {"drop", "deliver"}, default "drop"
        What the receiver does with a packet older than the newest already
        received: drop it (counted as stale) or deliver it flagged as stale.

    Examples
    --------
    >>> cfg = ChannelConfig(loss=GilbertElliottLoss.from_loss_and_burst(0.1, burst_ms=50),
    ...                     corruption=Corruption(rate=0.12, mode="noise"),
    ...                     delay=Delay(delay_s=0.02, jitter="normal", jitter_s=0.002))
    >>> ChannelConfig.from_dict(cfg.to_dict()) == cfg
    True
    """

    loss: LossModel | None = None
    outages: tuple[Outage, ...] = ()
    corruption: Corruption = field(default_factory=Corruption)
    delay: Delay = field(default_factory=Delay)
    period_s: float = 1e-3
    stale_policy: str = "drop"

    def __post_init__(self) -> None:
        owner = "ChannelConfig"
        if self.loss is not None and not isinstance(self.loss, BernoulliLoss | GilbertElliottLoss):
            raise ConfigError(
                f"{owner}: loss must be None, BernoulliLoss or GilbertElliottLoss, got "
                f"{type(self.loss).__name__}"
            )
        if not isinstance(self.corruption, Corruption):
            raise ConfigError(
                f"{owner}: corruption must be a Corruption, got {type(self.corruption).__name__}"
            )
        if not isinstance(self.delay, Delay):
            raise ConfigError(f"{owner}: delay must be a Delay, got {type(self.delay).__name__}")
        object.__setattr__(self, "outages", outages_from(self.outages))
        object.__setattr__(self, "period_s", positive(owner, "period_s", self.period_s))
        choice(owner, "stale_policy", self.stale_policy, STALE_POLICIES)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready nested dict; :meth:`from_dict` inverts it exactly."""
        return {
            "loss": None if self.loss is None else self.loss.to_dict(),
            "outages": [o.to_dict() for o in self.outages],
            "corruption": self.corruption.to_dict(),
            "delay": self.delay.to_dict(),
            "period_s": self.period_s,
            "stale_policy": self.stale_policy,
        }

    @classmethod
    def from_dict(cls, data: object) -> ChannelConfig:
        """Build and validate a configuration from :meth:`to_dict` output.

        Missing keys take their defaults; unknown keys are an error.
        """
        mapping = check_mapping(
            "channel config", data,
            ("loss", "outages", "corruption", "delay", "period_s", "stale_policy"),
        )
        kwargs: dict[str, object] = {}
        if "loss" in mapping:
            kwargs["loss"] = loss_from_dict(mapping["loss"])
        if "outages" in mapping:
            kwargs["outages"] = outages_from(mapping["outages"])
        if "corruption" in mapping:
            kwargs["corruption"] = Corruption.from_dict(mapping["corruption"])
        if "delay" in mapping:
            kwargs["delay"] = Delay.from_dict(mapping["delay"])
        for key in ("period_s", "stale_policy"):
            if key in mapping:
                kwargs[key] = mapping[key]
        return cls(**kwargs)  # type: ignore[arg-type]
