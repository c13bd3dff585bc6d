"""The names of the experiments' loss models: ``bernoulli``, ``ge<ms>`` and ``outage<ms>``."""

from __future__ import annotations

import re

from telesurg.errors import ConfigError

__all__ = ["parse_loss_model"]

_LOSS_MODEL = re.compile(r"^(bernoulli|ge(\d+(?:\.\d+)?)|outage(\d+(?:\.\d+)?))$")


def parse_loss_model(name: str) -> tuple[str, float]:
    """A loss model's family and its length in milliseconds.

    Parameters
    ----------
    name : str
        ``"bernoulli"``: independent loss at the cell's rate.  ``"geB"``:
        Gilbert-Elliott loss with mean bursts of ``B`` ms at the cell's
        overall loss rate.  ``"outageD"``: the cell's Bernoulli loss plus
        one outage of ``D`` ms, starting at a random time after skin contact.

    Returns
    -------
    family : {"bernoulli", "ge", "outage"}
    ms : float
        ``B`` or ``D`` (0 for ``bernoulli``).

    Raises
    ------
    ConfigError
        On any other name.

    Examples
    --------
    >>> parse_loss_model("ge50"), parse_loss_model("outage500"), parse_loss_model("bernoulli")
    (('ge', 50.0), ('outage', 500.0), ('bernoulli', 0.0))
    """
    m = _LOSS_MODEL.match(name) if isinstance(name, str) else None
    if m is None:
        raise ConfigError(f"loss model must be 'bernoulli', 'ge<ms>' or 'outage<ms>', got {name!r}")
    if m.group(2):
        return "ge", float(m.group(2))
    if m.group(3):
        return "outage", float(m.group(3))
    return "bernoulli", 0.0
