"""How many components BIC gives each mixture of the expert model, and how much that varies.

:func:`k_spread` fits :class:`~telesurg.model.ExpertModel` on synthetic expert
demonstrations as Experiment 1 does (``n_demos`` generated, the last held
out, the model fitted on the rest) for several data seeds, and once more for
several EM seeds (``random_state``) on one data set, and records per mixture
the chosen K, the samples and the effective samples the BIC counted, and
whether K reached ``kmax`` (BIC still falling: K set by the range, not the data).
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from telesurg.errors import ConfigError
from telesurg.model import ExpertModel

__all__ = ["KSpread", "MixtureK", "k_spread"]


@dataclass(frozen=True)
class MixtureK:
    """The K BIC chose for one mixture over repeated fits.

    Attributes
    ----------
    name : str
    ks : tuple of int
        Chosen K of each fit.
    n_samples : tuple of int
        Samples EM ran on, each fit.
    n_effective : tuple of float
        Independent samples the BIC counted, each fit.
    kmax : int
        Largest K the sweep tried.
    """

    name: str
    ks: tuple[int, ...]
    n_samples: tuple[int, ...]
    n_effective: tuple[float, ...]
    kmax: int

    @property
    def median(self) -> float:
        return float(np.median(self.ks))

    @property
    def at_kmax(self) -> int:
        """Number of fits whose K is ``kmax``."""
        return sum(k >= self.kmax for k in self.ks)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "ks": list(self.ks), "median": self.median, "min": min(self.ks),
                "max": max(self.ks), "n_samples": list(self.n_samples), "n_effective": list(self.n_effective),
                "kmax": self.kmax, "at_kmax": self.at_kmax}


@dataclass(frozen=True)
class KSpread:
    """Result of :func:`k_spread`.

    Attributes
    ----------
    over_data : dict of str to MixtureK
        One fit per data seed (``random_state`` fixed at its default).
    over_random_state : dict of str to MixtureK
        One fit per EM seed on the data of ``data_seeds[0]``.
    params : dict
        The model's parameters (``random_state`` as in ``over_data``).
    n_demos : int
        Demonstrations generated per data seed (one held out).
    data_seeds, random_states : tuple of int
    seconds_per_fit : float
        Mean wall time of one fit.
    """

    over_data: dict[str, MixtureK]
    over_random_state: dict[str, MixtureK]
    params: dict[str, Any]
    n_demos: int
    data_seeds: tuple[int, ...]
    random_states: tuple[int, ...]
    seconds_per_fit: float = field(default=0.0, compare=False)

    def to_dict(self) -> dict[str, Any]:
        return {"over_data": {k: v.to_dict() for k, v in self.over_data.items()},
                "over_random_state": {k: v.to_dict() for k, v in self.over_random_state.items()},
                "params": dict(self.params), "n_demos": self.n_demos, "data_seeds": list(self.data_seeds),
                "random_states": list(self.random_states), "seconds_per_fit": self.seconds_per_fit}

    def to_markdown(self) -> str:
        """One row per mixture: K over data seeds and over EM seeds, samples and effective samples."""
        lines = [
            f"| mixture | K over {len(self.data_seeds)} data seeds | median [min, max] | at kmax "
            f"| K over {len(self.random_states)} EM seeds | n samples | n effective (median [min, max]) |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, m in self.over_data.items():
            r = self.over_random_state[name]
            ne = m.n_effective
            lines.append(
                f"| {name} | {' '.join(map(str, m.ks))} | {m.median:g} [{min(m.ks)}, {max(m.ks)}] "
                f"| {m.at_kmax}/{len(m.ks)} | {' '.join(map(str, r.ks))} | {int(np.median(m.n_samples))} "
                f"| {np.median(ne):.0f} [{min(ne):.0f}, {max(ne):.0f}] |"
            )
        lines.append("")
        lines.append(f"kmax {self.params.get('kmax')}, n_init {self.params.get('n_init')}, bic_spacing_mm "
                     f"{self.params.get('bic_spacing_mm')}; {self.n_demos} demonstrations per data seed, fitted on "
                     f"{self.n_demos - 1}; {self.seconds_per_fit:.1f} s per fit.")
        return "\n".join(lines)


def _fits(fits: list[ExpertModel], kmax: int) -> dict[str, MixtureK]:
    names = list(fits[0].signals_)
    return {
        name: MixtureK(
            name,
            tuple(f.signals_[name].k for f in fits),
            tuple(f.signals_[name].n_samples for f in fits),
            tuple(float(f.signals_[name].n_effective or f.signals_[name].n_samples) for f in fits),
            kmax,
        )
        for name in names
    }


def k_spread(
    *,
    data_seeds: Iterable[int] = range(10),
    random_states: Iterable[int] = range(10),
    n_demos: int = 10,
    **params: Any,
) -> KSpread:
    """Fit the expert model over data seeds and over EM seeds; collect each mixture's K.

    Parameters
    ----------
    data_seeds : iterable of int, default 0..9
        Seeds of :func:`telesurg.sim.generate_demonstrations` (``numpy.random.default_rng(seed)``).
    random_states : iterable of int, default 0..9
        EM seeds, fitted on the data of the first data seed.
    n_demos : int, default 10
        Demonstrations per data seed; the last is held out, as in Experiment 1.
    **params
        :class:`~telesurg.model.ExpertModel` parameters (e.g. ``kmax=16``).

    Returns
    -------
    KSpread

    Raises
    ------
    ConfigError
        For no seeds, fewer than 3 demonstrations, or an unknown model parameter.
    """
    from telesurg.sim import generate_demonstrations

    data_seeds, random_states = tuple(data_seeds), tuple(random_states)
    if not data_seeds or not random_states:
        raise ConfigError("k_spread needs at least one data seed and one random_state")
    if n_demos < 3:
        raise ConfigError(f"k_spread needs n_demos >= 3 (fit on n_demos - 1 >= 2), found {n_demos}")
    base = ExpertModel().set_params(**params)
    kmax = int(base.kmax)

    def train(seed: int) -> Any:
        demos = generate_demonstrations(n_demos, np.random.default_rng(seed))
        return demos.without(demos[len(demos) - 1].demo_id)

    t0 = time.perf_counter()
    by_data = [ExpertModel(**base.get_params()).fit(train(s)) for s in data_seeds]
    first = train(data_seeds[0])
    by_rs = [ExpertModel(**{**base.get_params(), "random_state": r}).fit(first) for r in random_states]
    seconds = (time.perf_counter() - t0) / (len(by_data) + len(by_rs))
    return KSpread(_fits(by_data, kmax), _fits(by_rs, kmax), base.get_params(), n_demos, data_seeds, random_states,
                   seconds)
