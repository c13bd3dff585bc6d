"""Experiment 2 (section 3.2, Tables 1-2, Fig. 8): PED haptic assistance for novices.

Design
------
``participants`` simulated novices (15), drawn from **one** population
(:func:`telesurg.teleop.sample_teleoperator`), are randomised into the three
conditions -- ``NA`` (no haptic feedback), ``HA`` (force reflection), ``PEDA``
(force reflection + PED assistance) -- in groups of equal size (5), and each
performs ``trials`` insertions (5) in the closed loop of
:class:`telesurg.teleop.ClosedLoop` on a fresh surrogate wall each time.  The
groups differ only in what the master renders: the participant and the
trials' random draws do not depend on the condition.

Randomness
----------
One :class:`numpy.random.SeedSequence` root (from the caller's generator,
``config.seed`` by default) is spawned into: [0] the expert demonstrations
(when no model is given), [1] the randomisation of participants to groups
(``config.assignment_seed`` overrides it), [2 + i] participant ``i``, itself
spawned into its parameters and one stream per trial.  So participant ``i``
is the same person whatever group the randomisation puts them in, and every
trial is reproducible on any executor (serial, local processes, Dask).

Statistics
----------
Table 1: group means over all trials (with equal trials per participant,
the mean of participant means).  Table 2: **exact** Kruskal-Wallis tests,
overall (3 groups) and pairwise (2 groups), computed on **participant means**
(one value per participant, 5 per group).  Why participants: the five trials
of one participant are not independent observations -- they share the
participant's skill -- so treating 25 trials per group as independent would
overstate the evidence (pseudo-replication).  Participants were randomised,
so they are the experimental unit.  The exact null distribution enumerates
every assignment of the pooled (mid-)ranks to groups of the observed sizes,
C(15; 5, 5, 5) = 756,756 for the overall test and C(10; 5) = 252 pairwise,
by a dynamic programme over the groups' rank sums
(:func:`kruskal_wallis_exact`).

Counterfactual (optional, ``counterfactual=True``; three times the trials)
-------------------------------------------------------------------------
A simulation can do what a study cannot: run every participant's trials
(same person, same patients, same tremor) in all three conditions.  The
paired differences (participant means, mean +- standard error across
participants) isolate what the feedback itself does from which participants
the randomisation put in which group -- with 5 per group, the latter can
dominate the between-group comparison.

Note on the paper's Table 2: with 5 participants per group the smallest
attainable exact pairwise p-value is 2/252 = 0.0079; the paper's 0.0041 and
0.0043 (PEDA vs NA) are below it, so its pairwise tests cannot have been on
participant means (trials, 25 per group, would allow them).  We report ours
on participants, and the chi-square approximation on trials alongside.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy import stats

from telesurg.errors import ConfigError
from telesurg.experiments._exec import Executor, make_executor

__all__ = [
    "AssistanceConfig",
    "AssistanceResult",
    "GROUPS",
    "KruskalWallisResult",
    "METRICS",
    "PAPER_TABLE1",
    "PAPER_TABLE1_P",
    "PAPER_TABLE2",
    "StudyPlan",
    "kruskal_wallis_exact",
    "plan_study",
    "run",
]

#: The study's conditions, named by condition (the paper's letters are swapped between text and captions).
GROUPS: tuple[str, str, str] = ("NA", "HA", "PEDA")
#: Metric name -> JSON key.
METRICS: dict[str, str] = {"PD": "PD_mm", "PF": "PF_N", "DV": "DV_mm"}
#: The pairwise comparisons of Table 2 (first vs second).
PAIRS: tuple[tuple[str, str], ...] = (("HA", "NA"), ("PEDA", "NA"), ("PEDA", "HA"))

#: The paper's Table 1: group means.
PAPER_TABLE1: dict[str, dict[str, float]] = {
    "NA": {"PD_mm": 49.44, "PF_N": 30.24, "DV_mm": 18.5},
    "HA": {"PD_mm": 37.94, "PF_N": 24.02, "DV_mm": 6.72},
    "PEDA": {"PD_mm": 33.44, "PF_N": 19.44, "DV_mm": 7.02},
}
#: The paper's Table 1: overall p-values.
PAPER_TABLE1_P: dict[str, float] = {"PD": 0.0061, "PF": 0.0073, "DV": 0.0024}
#: The paper's Table 2: exact Kruskal-Wallis pairwise p-values.
PAPER_TABLE2: dict[str, dict[str, float]] = {
    "HA_vs_NA": {"PD": 0.0516, "PF": 0.0581, "DV": 0.0062},
    "PEDA_vs_NA": {"PD": 0.0041, "PF": 0.0043, "DV": 0.0079},
    "PEDA_vs_HA": {"PD": 0.2344, "PF": 0.2222, "DV": 0.8413},
}

# Largest dynamic-programming table of the exact test (float64 entries).
_MAX_DP_STATES = 30_000_000


# ============================================================== exact Kruskal-Wallis
@dataclass(frozen=True)
class KruskalWallisResult:
    """An exact Kruskal-Wallis test.

    Attributes
    ----------
    statistic : float
        ``H``, tie-corrected.
    pvalue : float
        ``P(H >= H_observed)`` over all assignments of the pooled ranks to
        groups of the observed sizes (each equally likely under the null).
    n_assignments : int
        Number of those assignments (the multinomial coefficient).
    pvalue_chi2 : float
        The chi-square approximation (``scipy.stats.kruskal``), for comparison.
    """

    statistic: float
    pvalue: float
    n_assignments: int
    pvalue_chi2: float


def kruskal_wallis_exact(*samples: ArrayLike) -> KruskalWallisResult:
    """Exact Kruskal-Wallis test by enumeration of rank assignments (dynamic programme).

    The statistic depends on an assignment only through the groups' rank
    sums, ``H = [12 / (N (N+1)) sum R_j^2 / n_j - 3 (N+1)] / C`` (``C`` the tie
    correction, the same for every assignment), so the null distribution is
    the distribution of the rank sums over all ``N! / prod n_j!`` equally
    likely assignments.  It is counted exactly by processing the pooled
    observations one by one and tracking, for every reachable (count, rank
    sum) of groups ``1..k-1``, the number of ways to reach it (doubled
    mid-ranks keep the sums integer when there are ties).  For 3 groups of 5
    that is 756,756 assignments in ~0.6 M states; the result equals a
    brute-force enumeration (tested).

    Parameters
    ----------
    *samples : array_like
        Two or more groups of observations (finite).

    Returns
    -------
    KruskalWallisResult

    Raises
    ------
    ConfigError
        With fewer than two non-empty groups, non-finite values, all values
        equal, or a problem too large to enumerate.

    Examples
    --------
    >>> r = kruskal_wallis_exact([1, 2, 3], [4, 5, 6], [7, 8, 9])
    >>> r.n_assignments, round(r.pvalue, 5)   # 6 of 1680 assignments are this extreme
    (1680, 0.00357)
    """
    groups = [np.asarray(s, dtype=np.float64).ravel() for s in samples]
    if len(groups) < 2 or any(g.size == 0 for g in groups):
        raise ConfigError("the Kruskal-Wallis test needs at least two non-empty groups")
    pooled = np.concatenate(groups)
    if not np.all(np.isfinite(pooled)):
        raise ConfigError("Kruskal-Wallis: observations must be finite")
    sizes = [int(g.size) for g in groups]
    n_total = int(pooled.size)
    ranks = stats.rankdata(pooled)
    r2 = np.rint(2.0 * ranks).astype(np.int64)  # doubled mid-ranks: integers
    _, tie_counts = np.unique(pooled, return_counts=True)
    tie = 1.0 - float(np.sum(tie_counts**3 - tie_counts)) / float(n_total**3 - n_total)
    if tie <= 0.0:
        raise ConfigError("Kruskal-Wallis: all observations are equal")
    k = len(groups)
    # Observed sum of R_j^2 / n_j (doubled ranks) and H.
    bounds = np.cumsum([0, *sizes])
    sums_obs = [int(np.sum(r2[bounds[j] : bounds[j + 1]])) for j in range(k)]
    stat_obs = sum(s * s / n for s, n in zip(sums_obs, sizes, strict=True))
    h_obs = (12.0 / (n_total * (n_total + 1)) * (stat_obs / 4.0) - 3.0 * (n_total + 1)) / tie
    # Dynamic programme over groups 1..k-1 (group k takes the rest).
    r_sorted = np.sort(r2)[::-1]
    s_max = [int(np.sum(r_sorted[: sizes[j]])) for j in range(k - 1)]
    shape = tuple(sizes[j] + 1 for j in range(k - 1)) + tuple(s + 1 for s in s_max)
    n_states = int(np.prod(shape))
    if n_states > _MAX_DP_STATES:
        raise ConfigError(
            f"exact Kruskal-Wallis with group sizes {sizes} needs {n_states:,} states "
            f"(> {_MAX_DP_STATES:,}): use fewer or smaller groups (e.g. participant means)"
        )
    ways = np.zeros(shape)
    ways[(0,) * (2 * (k - 1))] = 1.0
    m = k - 1
    for r in r2.tolist():
        new = ways.copy()  # the observation goes to group k
        for j in range(m):
            if r > s_max[j]:
                continue
            dst = [slice(None)] * (2 * m)
            src = [slice(None)] * (2 * m)
            dst[j] = slice(1, None)
            src[j] = slice(None, -1)
            dst[m + j] = slice(r, None)
            src[m + j] = slice(None, s_max[j] + 1 - r)
            new[tuple(dst)] += ways[tuple(src)]
        ways = new
    final = ways[tuple(sizes[:m])]  # shape (s_max_1 + 1, ..., s_max_{k-1} + 1)
    grids = np.meshgrid(*[np.arange(s + 1, dtype=np.float64) for s in s_max], indexing="ij")
    rest = float(np.sum(r2)) - sum(grids)
    stat = sum(g * g / n for g, n in zip(grids, sizes[:m], strict=True)) + rest * rest / sizes[m]
    total = float(np.sum(final))
    n_assign = math.factorial(n_total)
    for n in sizes:
        n_assign //= math.factorial(n)
    if abs(total - n_assign) > 0.5:  # pragma: no cover - an internal invariant
        raise ConfigError(f"exact Kruskal-Wallis: counted {total} assignments, expected {n_assign}")
    extreme = stat >= stat_obs - 1e-9 * max(1.0, abs(stat_obs))
    p = float(np.sum(final[extreme & (rest >= 0)])) / total
    p_chi2 = float(stats.chi2.sf(h_obs, k - 1))
    return KruskalWallisResult(float(h_obs), min(1.0, p), n_assign, p_chi2)


# ============================================================== configuration and plan
@dataclass(frozen=True)
class AssistanceConfig:
    """Settings of Experiment 2.

    Parameters
    ----------
    participants : int, default 15
        Simulated novices (>= 3), randomised into the three groups as evenly as possible.
    trials : int, default 5
        Insertions per participant (>= 1).
    seed : int, default 2016
        Seed used when :func:`run` gets no generator.
    expert_model : ExpertModel, optional
        The expert model behind PEDA and the DV reference; by default fitted
        on ``generate_demonstrations(n_expert_demos, ...)`` from the study's
        own stream.
    n_expert_demos : int, default 15
        Synthetic expert demonstrations for the default model (>= 2).
    closed_loop : ClosedLoopConfig, optional
        The loop's settings (default ``ClosedLoopConfig()``).
    assignment_seed : int, optional
        Seed of the randomisation alone (default: from the study's stream).
    counterfactual : bool, default False
        Also run every participant's trials in the two other conditions
        (paired analysis, see the module docstring; triples the run time).
    """

    participants: int = 15
    trials: int = 5
    seed: int = 2016
    expert_model: Any = None
    n_expert_demos: int = 15
    closed_loop: Any = None
    assignment_seed: int | None = None
    counterfactual: bool = False

    def __post_init__(self) -> None:
        from telesurg.model import ExpertModel
        from telesurg.teleop import ClosedLoopConfig

        for name, lo in (("participants", 3), ("trials", 1), ("n_expert_demos", 2), ("seed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
                raise ConfigError(f"AssistanceConfig.{name} must be an integer >= {lo}, found {v!r}")
        if self.assignment_seed is not None and (
            isinstance(self.assignment_seed, bool) or not isinstance(self.assignment_seed, int | np.integer)
            or self.assignment_seed < 0
        ):
            raise ConfigError(f"AssistanceConfig.assignment_seed must be None or an integer >= 0, "
                              f"found {self.assignment_seed!r}")
        if self.expert_model is not None and not isinstance(self.expert_model, ExpertModel):
            raise ConfigError(f"AssistanceConfig.expert_model must be an ExpertModel, "
                              f"found {type(self.expert_model).__name__}")
        if self.closed_loop is None:
            object.__setattr__(self, "closed_loop", ClosedLoopConfig())
        elif not isinstance(self.closed_loop, ClosedLoopConfig):
            raise ConfigError(f"AssistanceConfig.closed_loop must be a ClosedLoopConfig, "
                              f"found {type(self.closed_loop).__name__}")

    @classmethod
    def smoke(cls) -> AssistanceConfig:
        """A small end-to-end configuration for tests: 6 participants x 2 trials."""
        return cls(participants=6, trials=2, n_expert_demos=8)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary."""
        return {
            "participants": self.participants,
            "trials": self.trials,
            "seed": self.seed,
            "n_expert_demos": self.n_expert_demos,
            "expert_model": "given" if self.expert_model is not None else "fitted on synthetic expert demonstrations",
            "assignment_seed": self.assignment_seed,
            "counterfactual": self.counterfactual,
            "closed_loop": self.closed_loop.to_dict(),
        }


@dataclass(frozen=True, eq=False)
class StudyPlan:
    """Who is in the study, in which group, with which random streams.

    Attributes
    ----------
    participants : tuple of TeleoperatorParams
        Participant ``i``'s parameters (independent of the group).
    groups : tuple of str
        Participant ``i``'s condition.
    trial_seeds : tuple of tuple of SeedSequence
        ``trial_seeds[i][j]``: the stream of participant ``i``'s trial ``j``.
    model_seed : SeedSequence
        Stream of the default expert demonstrations.
    """

    participants: tuple[Any, ...]
    groups: tuple[str, ...]
    trial_seeds: tuple[tuple[np.random.SeedSequence, ...], ...]
    model_seed: np.random.SeedSequence


def _root(config: AssistanceConfig, rng: np.random.Generator | None) -> np.random.SeedSequence:
    if rng is None:
        return np.random.SeedSequence(int(config.seed))
    if not isinstance(rng, np.random.Generator):
        raise ConfigError(f"rng must be a numpy.random.Generator, found {type(rng).__name__}")
    return np.random.SeedSequence(int(rng.integers(0, 2**63 - 1)))


def plan_study(config: AssistanceConfig, rng: np.random.Generator | None = None) -> StudyPlan:
    """Draw the participants and randomise them into groups (see the module docstring).

    Parameters
    ----------
    config : AssistanceConfig
    rng : numpy.random.Generator, optional
        Source of the study's root seed; ``np.random.default_rng`` of
        ``config.seed``'s sequence when omitted.

    Returns
    -------
    StudyPlan
    """
    from telesurg.teleop import sample_teleoperator

    if not isinstance(config, AssistanceConfig):
        raise ConfigError(f"config must be an AssistanceConfig, found {type(config).__name__}")
    root = _root(config, rng)
    n = config.participants
    children = root.spawn(2 + n)
    assign_ss = children[1] if config.assignment_seed is None else np.random.SeedSequence(int(config.assignment_seed))
    labels = np.array([GROUPS[i % 3] for i in range(n)])  # balanced: sizes differ by at most one
    groups = tuple(str(g) for g in np.random.default_rng(assign_ss).permutation(labels))
    participants = []
    trial_seeds = []
    for i in range(n):
        streams = children[2 + i].spawn(1 + config.trials)
        participants.append(sample_teleoperator(np.random.default_rng(streams[0])))
        trial_seeds.append(tuple(streams[1:]))
    return StudyPlan(tuple(participants), groups, tuple(trial_seeds), children[0])


# ============================================================== trials (executor tasks)
@dataclass(frozen=True)
class _TrialTask:
    model: dict[str, Any]
    loop_config: Any
    participant_index: int
    trial: int
    group: str
    participant: Any
    seed: np.random.SeedSequence


# One ClosedLoop per worker process, model and loop configuration: building one
# (URDFs, IK solver, kernels) takes about a second, a trial one to two.
_LOOPS: dict[tuple[str, Any], Any] = {}


def _loop_for(model: dict[str, Any], loop_config: Any) -> Any:
    from telesurg.model import model_from_dict
    from telesurg.teleop import ClosedLoop

    key = (str(model["sha256"]), loop_config)
    loop = _LOOPS.get(key)
    if loop is None:
        if len(_LOOPS) >= 2:
            _LOOPS.clear()
        loop = _LOOPS[key] = ClosedLoop(model_from_dict(model), loop_config)
    return loop


def _run_trial_task(task: _TrialTask) -> Any:
    """Executor task: one trial (top-level and picklable for spawned workers)."""
    loop = _loop_for(task.model, task.loop_config)
    return loop.run_trial(task.participant, task.group, np.random.default_rng(task.seed))


# ============================================================== result
def _summary(values: Sequence[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=np.float64)
    return {
        "mean": float(np.mean(a)),
        "sd": float(np.std(a, ddof=1)) if a.size > 1 else 0.0,
        "median": float(np.median(a)),
        "min": float(np.min(a)),
        "max": float(np.max(a)),
    }


@dataclass(frozen=True, eq=False)
class AssistanceResult:
    """Result of Experiment 2 (serialise with :meth:`to_dict`: DESIGN.md's ``assistance`` shape).

    Attributes
    ----------
    config : AssistanceConfig
    plan : StudyPlan
    trials : list of dict
        One row per trial: ``participant``, ``group``, ``trial``, ``PD_mm``,
        ``PF_N``, ``DV_mm``, ``completed`` and the trial's other metrics.
    trial_results : list of TrialResult
        The simulated trials, same order (traces included).
    means : dict
        ``means[group][key]``, mean over the group's trials (Table 1).
    participant_means : dict
        ``participant_means[group][key]``: list of the group's participant means.
    kruskal_wallis : dict
        Exact p-values on participant means: ``overall`` and ``HA_vs_NA``,
        ``PEDA_vs_NA``, ``PEDA_vs_HA``, each ``{"PD": p, "PF": p, "DV": p}``.
    kruskal_wallis_tests : dict
        The same, as :class:`KruskalWallisResult` objects (statistic, chi-square p).
    completion : dict
        Task completion per group and overall.
    model_info : dict
        The expert model used (K per signal, depth range, source).
    counterfactual : dict or None
        With ``config.counterfactual``: ``means[mode][key]`` over every
        participant, and ``paired[pair][metric]`` = ``{"mean", "se", "n"}`` of
        the participants' paired differences (first minus second of the pair).
    seconds : dict
        Wall-clock times (model, trials, statistics, total).
    executor : str
    """

    config: AssistanceConfig
    plan: StudyPlan
    trials: list[dict[str, Any]]
    trial_results: list[Any]
    means: dict[str, dict[str, float]]
    participant_means: dict[str, dict[str, list[float]]]
    kruskal_wallis: dict[str, dict[str, float]]
    kruskal_wallis_tests: dict[str, dict[str, KruskalWallisResult]]
    completion: dict[str, Any]
    model_info: dict[str, Any]
    counterfactual: dict[str, Any] | None = None
    seconds: dict[str, float] = field(default_factory=dict)
    executor: str = ""

    # ------------------------------------------------------------------ derived tables
    def agreement(self) -> dict[str, dict[str, dict[str, Any]]]:
        """Direction of every effect against the paper's Table 1.

        ``agreement[metric][pair]`` = ``{"ours_mm_or_N": d, "paper": d, "agrees": bool}``
        with ``d`` = mean(first) - mean(second) of the pair (e.g. ``HA_vs_NA``).
        """
        out: dict[str, dict[str, dict[str, Any]]] = {}
        for metric, key in METRICS.items():
            out[metric] = {}
            for a, b in PAIRS:
                ours = self.means[a][key] - self.means[b][key]
                paper = PAPER_TABLE1[a][key] - PAPER_TABLE1[b][key]
                out[metric][f"{a}_vs_{b}"] = {
                    "ours": ours, "paper": paper, "agrees": bool(np.sign(ours) == np.sign(paper)),
                }
        return out

    def table1(self) -> list[dict[str, Any]]:
        """Table 1 rows: metric, ours and the paper's mean per group, overall exact p."""
        rows = []
        for metric, key in METRICS.items():
            row: dict[str, Any] = {"metric": metric, "unit": key.split("_")[1]}
            for g in GROUPS:
                row[g] = self.means[g][key]
                row[f"{g}_paper"] = PAPER_TABLE1[g][key]
            row["p"] = self.kruskal_wallis["overall"][metric]
            row["p_paper"] = PAPER_TABLE1_P[metric]
            rows.append(row)
        return rows

    def table2(self) -> list[dict[str, Any]]:
        """Table 2 rows: pair, ours and the paper's exact p per metric."""
        rows = []
        for a, b in PAIRS:
            name = f"{a}_vs_{b}"
            row: dict[str, Any] = {"comparison": f"{a} vs. {b}"}
            for metric in METRICS:
                row[metric] = self.kruskal_wallis[name][metric]
                row[f"{metric}_paper"] = PAPER_TABLE2[name][metric]
            rows.append(row)
        return rows

    def to_dict(self) -> dict[str, Any]:
        """DESIGN.md's ``assistance`` JSON (``means``, ``trials``, ``kruskal_wallis``) plus more keys."""
        tests = {
            name: {m: {"H": t.statistic, "p_exact": t.pvalue, "p_chi2": t.pvalue_chi2, "n_assignments": t.n_assignments}
                   for m, t in by_metric.items()}
            for name, by_metric in self.kruskal_wallis_tests.items()
        }
        trial_level: dict[str, dict[str, float]] = {}
        for name, groups in (("overall", GROUPS), *((f"{a}_vs_{b}", (a, b)) for a, b in PAIRS)):
            trial_level[name] = {}
            for metric, key in METRICS.items():
                samples = [[r[key] for r in self.trials if r["group"] == g] for g in groups]
                trial_level[name][metric] = float(stats.kruskal(*samples).pvalue)
        return {
            "means": self.means,
            "trials": self.trials,
            "kruskal_wallis": self.kruskal_wallis,
            "kruskal_wallis_unit": "participant means (one value per participant); exact enumeration",
            "kruskal_wallis_tests": tests,
            "kruskal_wallis_trials_chi2": trial_level,
            "participant_means": self.participant_means,
            "group_summary": {
                g: {key: _summary(self.participant_means[g][key]) for key in METRICS.values()} for g in GROUPS
            },
            "groups": {str(i): g for i, g in enumerate(self.plan.groups)},
            "participants": [p.to_dict() for p in self.plan.participants],
            "completion": self.completion,
            "agreement": self.agreement(),
            "paper": {"table1": PAPER_TABLE1, "table1_p": PAPER_TABLE1_P, "table2": PAPER_TABLE2},
            "config": self.config.to_dict(),
            "model": self.model_info,
            **({"counterfactual": self.counterfactual} if self.counterfactual is not None else {}),
            "seconds": self.seconds,
            "executor": self.executor,
        }


# ============================================================== run
def _model_info(model: Any) -> dict[str, Any]:
    return {
        "k": {name: int(s.k) for name, s in model.signals_.items()},
        "depth_range_mm": [float(v) for v in model.depth_range_mm_],
        "n_demos": int(model.n_demos_),
        "source": dict(model.source_),
    }


def _paired(rows: list[dict[str, Any]], n_participants: int) -> dict[str, Any]:
    """Counterfactual analysis: every participant in every condition (participant means)."""
    pm = np.empty((len(GROUPS), n_participants, len(METRICS)))
    for gi, g in enumerate(GROUPS):
        for i in range(n_participants):
            mine = [r for r in rows if r["participant"] == i and r["group"] == g]
            pm[gi, i] = [np.mean([r[key] for r in mine]) for key in METRICS.values()]
    means = {g: {key: float(np.mean(pm[gi, :, ki])) for ki, key in enumerate(METRICS.values())}
             for gi, g in enumerate(GROUPS)}
    paired: dict[str, dict[str, dict[str, float]]] = {}
    for a, b in PAIRS:
        d = pm[GROUPS.index(a)] - pm[GROUPS.index(b)]
        paired[f"{a}_vs_{b}"] = {
            metric: {
                "mean": float(np.mean(d[:, ki])),
                "se": float(np.std(d[:, ki], ddof=1) / math.sqrt(n_participants)) if n_participants > 1 else 0.0,
                "n": n_participants,
            }
            for ki, metric in enumerate(METRICS)
        }
    return {"means": means, "paired": paired, "unit": "participant means, every participant in every condition"}


def run(
    config: AssistanceConfig,
    rng: np.random.Generator | None = None,
    *,
    executor: Executor | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> AssistanceResult:
    """Run Experiment 2.

    Parameters
    ----------
    config : AssistanceConfig
    rng : numpy.random.Generator, optional
        Source of the study's root seed (see the module docstring); defaults
        to ``config.seed``.
    executor : Executor, optional
        Runs the trials (:class:`~telesurg.experiments.SerialExecutor`,
        :class:`~telesurg.experiments.ProcessExecutor`, Dask); default: one
        local process per CPU.  Results do not depend on it.
    progress : callable, optional
        ``progress(done, total)`` after each trial.

    Returns
    -------
    AssistanceResult

    Raises
    ------
    ConfigError
        On an invalid configuration.

    Notes
    -----
    The default executor spawns worker processes: in a script, call ``run``
    under ``if __name__ == "__main__":`` (or pass ``SerialExecutor()``).  The
    15 x 5 study is ~90 s of compute (50-70 us per 1 kHz tick, ~18 s of
    simulated insertion per trial): about a minute on 2 idle cores.

    Examples
    --------
    >>> from telesurg.experiments import AssistanceConfig, SerialExecutor, run_assistance  # doctest: +SKIP
    >>> result = run_assistance(AssistanceConfig(participants=6, trials=2), executor=SerialExecutor())  # doctest: +SKIP
    >>> result.to_dict()["kruskal_wallis"]["overall"]  # doctest: +SKIP
    {'PD': ..., 'PF': ..., 'DV': ...}
    """
    from telesurg.model import ExpertModel, model_to_dict
    from telesurg.sim import generate_demonstrations

    t_start = time.perf_counter()
    plan = plan_study(config, rng)
    seconds: dict[str, float] = {}
    model = config.expert_model
    t0 = time.perf_counter()
    if model is None:
        demos = generate_demonstrations(config.n_expert_demos, np.random.default_rng(plan.model_seed))
        model = ExpertModel().fit(demos)
    model_dict = model_to_dict(model)
    seconds["model"] = time.perf_counter() - t0
    if executor is None:
        executor = make_executor(os.cpu_count() or 1)
    modes = GROUPS if config.counterfactual else (None,)
    tasks = [
        _TrialTask(model_dict, config.closed_loop, i, j, plan.groups[i] if m is None else m, plan.participants[i],
                   plan.trial_seeds[i][j])
        for i in range(config.participants)
        for j in range(config.trials)
        for m in modes
    ]
    t0 = time.perf_counter()
    results = executor.map(_run_trial_task, tasks, progress)
    seconds["trials"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    everything = [{"participant": task.participant_index, "group": task.group, "trial": task.trial, **res.metrics()}
                  for task, res in zip(tasks, results, strict=True)]
    in_study = [task.group == plan.groups[task.participant_index] for task in tasks]
    rows = [r for r, keep in zip(everything, in_study, strict=True) if keep]
    study_results = [r for r, keep in zip(results, in_study, strict=True) if keep]
    counterfactual = _paired(everything, config.participants) if config.counterfactual else None
    # Participant means, then group means and the exact tests.
    pmeans: dict[str, dict[str, list[float]]] = {g: {key: [] for key in METRICS.values()} for g in GROUPS}
    for i in range(config.participants):
        mine = [r for r in rows if r["participant"] == i]
        for key in METRICS.values():
            pmeans[plan.groups[i]][key].append(float(np.mean([r[key] for r in mine])))
    means = {g: {key: float(np.mean([r[key] for r in rows if r["group"] == g])) for key in METRICS.values()}
             for g in GROUPS}
    tests: dict[str, dict[str, KruskalWallisResult]] = {"overall": {}}
    for metric, key in METRICS.items():
        tests["overall"][metric] = kruskal_wallis_exact(*[pmeans[g][key] for g in GROUPS])
    for a, b in PAIRS:
        name = f"{a}_vs_{b}"
        tests[name] = {metric: kruskal_wallis_exact(pmeans[a][key], pmeans[b][key]) for metric, key in METRICS.items()}
    kw = {name: {m: t.pvalue for m, t in by.items()} for name, by in tests.items()}
    completion: dict[str, Any] = {}
    for g in GROUPS:
        members = [i for i in range(config.participants) if plan.groups[i] == g]
        completion[g] = {
            "participants": len(members),
            "participants_completing_every_trial": sum(
                all(r["completed"] for r in rows if r["participant"] == i) for i in members
            ),
            "trials": sum(1 for r in rows if r["group"] == g),
            "trials_completed": sum(1 for r in rows if r["group"] == g and r["completed"]),
        }
    completion["all_participants_completed"] = all(r["completed"] for r in rows)
    seconds["statistics"] = time.perf_counter() - t0
    seconds["total"] = time.perf_counter() - t_start
    return AssistanceResult(
        config=config,
        plan=plan,
        trials=rows,
        trial_results=study_results,
        means=means,
        participant_means=pmeans,
        kruskal_wallis=kw,
        kruskal_wallis_tests=tests,
        completion=completion,
        model_info=_model_info(model),
        counterfactual=counterfactual,
        seconds=seconds,
        executor=repr(executor),
    )
