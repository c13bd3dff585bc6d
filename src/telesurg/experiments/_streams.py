"""Tele-operation streams from a demonstration: what is sent, what each receiver knows by itself.

The two streams, their ``aux`` inputs, the approach kept before skin contact and how breakthroughs are
found: ``docs/experiments.md``.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from telesurg.align import depth_profile, detect_punctures
from telesurg.align._depth import CONTACT_HOLD_SAMPLES, DEFAULT_CONTACT_FORCE_N
from telesurg.data import Demonstration
from telesurg.errors import DataError

__all__ = ["APPROACH_S", "STREAM_KINDS", "STREAM_UNITS", "Breakthrough", "Stream", "demo_fingerprint",
           "streams_from_demo"]

#: The two tele-operation streams.
STREAM_KINDS: tuple[str, str] = ("position", "force")
#: Units of each stream's values and scores, as they appear in JSON keys (``position_rms_mm``).
STREAM_UNITS: dict[str, str] = {"position": "mm", "force": "N"}
#: Free approach kept before skin contact, seconds.
APPROACH_S = 0.1


@dataclass(frozen=True)
class Breakthrough:
    """A true breakthrough in a stream's coordinates.

    Attributes
    ----------
    index : int
        First sample whose axial force is below ``before_N - drop_N / 2``.
    before_N, after_N : float
        Axial force at the peak and at the bottom of the drop.
    """

    index: int
    before_N: float
    after_N: float

    @property
    def drop_N(self) -> float:
        """Size of the fall, N."""
        return self.before_N - self.after_N


@dataclass(frozen=True, eq=False)
class Stream:
    """One stream of one demonstration, ready to impair and score.

    Attributes
    ----------
    fingerprint : str
        :func:`demo_fingerprint` of the demonstration it was cut from (leakage checks).
    truth : ndarray, shape (n, 3)
        What is sent, tick by tick (mm or N).
    aux : ndarray, shape (n, k)
        What the receiver knows by itself at each tick: ``[z_contact_mm, fz_N]``
        for the position stream, ``[depth_mm]`` for the force stream.
    contact : int
        Index of skin contact in the stream.
    breakthroughs : tuple of Breakthrough
        True breakthroughs (the same instants for both streams of a demo).
    """

    kind: str
    demo_id: str
    fingerprint: str
    truth: NDArray[np.float64]
    aux: NDArray[np.float64]
    period_s: float
    contact: int
    breakthroughs: tuple[Breakthrough, ...]

    @property
    def n(self) -> int:
        """Number of ticks."""
        return int(self.truth.shape[0])

    @property
    def t_s(self) -> NDArray[np.float64]:
        """Tick times from 0, seconds, shape (n,)."""
        return np.arange(self.n, dtype=np.float64) * self.period_s


def demo_fingerprint(demo: Demonstration) -> str:
    """A content fingerprint, whatever the id: 16 hex digits of the SHA-256 of the samples (float64)."""
    h = hashlib.sha256()
    for arr in (demo.t_s, demo.position_mm, demo.force_N, demo.torque_Nm):
        h.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
    return h.hexdigest()[:16]


def _contact_known(fz: NDArray[np.float64], contact_force_N: float) -> int:
    """First sample at which a causal detector has seen ``hold`` samples above threshold."""
    above = (fz > contact_force_N).astype(np.int64)
    run = np.convolve(above, np.ones(CONTACT_HOLD_SAMPLES, dtype=np.int64), mode="valid")
    starts = np.flatnonzero(run == CONTACT_HOLD_SAMPLES)
    return int(starts[0]) + CONTACT_HOLD_SAMPLES - 1 if starts.size else fz.size


def streams_from_demo(
    demo: Demonstration, *, approach_s: float = APPROACH_S, contact_force_N: float = DEFAULT_CONTACT_FORCE_N
) -> dict[str, Stream]:
    """Cut the position and force streams out of one demonstration: ``{"position": Stream, "force": Stream}``.

    Parameters
    ----------
    demo : Demonstration
        A recording at a constant rate (1 kHz for the built-in data).
    approach_s : float, default 0.1
        Time kept before skin contact, seconds.
    contact_force_N : float, default 1.0
        Axial force that marks skin contact (as for the expert model).

    Raises
    ------
    DataError
        If the tool never touches the tissue, the sampling is not uniform, or
        fewer than 10 samples follow the contact (names the demo).
    """
    profile = depth_profile(demo, contact_force_N=contact_force_N)  # DataError without contact
    dts = np.diff(demo.t_s)
    if dts.size == 0:
        raise DataError("a stream needs more than one sample", demo=demo.demo_id)
    period = round(float(np.median(dts)), 12)  # a CSV's decimal times: 0.001, not 0.0009999999999998899
    if not np.allclose(dts, period, rtol=1e-3, atol=1e-9):
        raise DataError(
            f"streams need a constant sample period; found periods {dts.min():.6g}-{dts.max():.6g} s",
            demo=demo.demo_id,
        )
    c = profile.contact_index
    start = max(0, c - int(round(approach_s / period)))
    if demo.n_samples - c < 10:
        raise DataError(f"only {demo.n_samples - c} samples after skin contact: too short to stream", demo=demo.demo_id)
    fz = demo.force_N[:, 2]
    z_contact = float(demo.position_mm[c, 2] - profile.depth_mm[c])
    known = _contact_known(fz, contact_force_N)
    slave_aux = np.full((demo.n_samples, 2), np.nan)
    slave_aux[known:, 0] = z_contact
    slave_aux[:, 1] = fz
    breakthroughs = []
    for p in detect_punctures(demo, profile):
        half = p.force_before_N - p.drop_N / 2.0
        after = np.flatnonzero(fz[p.index + 1 :] <= half)
        if after.size:
            breakthroughs.append(Breakthrough(int(p.index + 1 + after[0]) - start, p.force_before_N, p.force_after_N))
    fingerprint = demo_fingerprint(demo)
    common = dict(demo_id=demo.demo_id, fingerprint=fingerprint, period_s=period, contact=c - start,
                  breakthroughs=tuple(breakthroughs))
    return {
        "position": Stream(kind="position", truth=np.ascontiguousarray(demo.position_mm[start:]),
                           aux=np.ascontiguousarray(slave_aux[start:]), **common),  # type: ignore[arg-type]
        "force": Stream(kind="force", truth=np.ascontiguousarray(demo.force_N[start:]),
                        aux=np.ascontiguousarray(profile.depth_mm[start:, None]), **common),  # type: ignore[arg-type]
    }
