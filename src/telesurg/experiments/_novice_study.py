"""Experiment 2 (section 3.2, Tables 1-2, Fig. 8): the simulated novice study of PED haptic assistance.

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
(:func:`~telesurg.experiments._stats.kruskal_wallis_exact`).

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
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from telesurg._validation import check_rng, integer
from telesurg.errors import ConfigError
from telesurg.experiments._exec import Executor, make_executor
from telesurg.experiments._stats import KruskalWallisResult, kruskal_wallis_exact
from telesurg.experiments._study_result import (
    GROUPS,
    METRICS,
    PAIRS,
    PAPER_TABLE1,
    PAPER_TABLE1_P,
    PAPER_TABLE2,
    AssistanceResult,
)

if TYPE_CHECKING:
    from telesurg.model import ExpertModel
    from telesurg.teleop import ClosedLoopConfig, TeleoperatorParams, TrialResult

# The groups, metrics, the paper's tables and the exact test live with the result and the statistics;
# listed here too, so the ``telesurg.experiments.assistance`` namespace keeps every name of Experiment 2.

__all__ = [
    "AssistanceConfig",
    "AssistanceResult",
    "GROUPS",
    "KruskalWallisResult",
    "METRICS",
    "PAIRS",
    "PAPER_TABLE1",
    "PAPER_TABLE1_P",
    "PAPER_TABLE2",
    "StudyPlan",
    "kruskal_wallis_exact",
    "plan_study",
    "run",
]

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
    expert_model: ExpertModel | None = None
    n_expert_demos: int = 15
    closed_loop: ClosedLoopConfig = None  # type: ignore[assignment]  # None: ClosedLoopConfig(), set when built
    assignment_seed: int | None = None
    counterfactual: bool = False

    def __post_init__(self) -> None:
        from telesurg.model import ExpertModel
        from telesurg.teleop import ClosedLoopConfig

        for name, lo in (("participants", 3), ("trials", 1), ("n_expert_demos", 2), ("seed", 0)):
            integer("AssistanceConfig", name, getattr(self, name), lo)
        if self.assignment_seed is not None:
            integer("AssistanceConfig", "assignment_seed", self.assignment_seed, 0)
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
        """A small end-to-end configuration for tests: 6 participants x 2 trials.

        Returns
        -------
        AssistanceConfig
        """
        return cls(participants=6, trials=2, n_expert_demos=8)

    def to_dict(self) -> dict[str, Any]:
        """The settings as JSON (the expert model and the loop configuration summarised).

        Returns
        -------
        dict
        """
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

    participants: tuple[TeleoperatorParams, ...]
    groups: tuple[str, ...]
    trial_seeds: tuple[tuple[np.random.SeedSequence, ...], ...]
    model_seed: np.random.SeedSequence


def _root(config: AssistanceConfig, rng: np.random.Generator | None) -> np.random.SeedSequence:
    """The study's root sequence: ``config.seed``'s, or one draw of the caller's generator."""
    if rng is None:
        return np.random.SeedSequence(int(config.seed))
    return np.random.SeedSequence(int(check_rng("plan_study", rng).integers(0, 2**63 - 1)))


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

    Raises
    ------
    ConfigError
        If ``config`` is not an :class:`AssistanceConfig` or ``rng`` not a Generator.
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
    """One trial, as an executor task (picklable: the model travels as ``model_to_dict()``).

    Attributes
    ----------
    model : dict
        The expert model, as ``model_to_dict()``.
    loop_config : ClosedLoopConfig
    participant_index : int
    trial : int
        The trial's index among the participant's trials.
    group : {"NA", "HA", "PEDA"}
        The condition it runs in (the participant's group, or another one in
        the counterfactual runs).
    participant : TeleoperatorParams
    seed : SeedSequence
        The trial's random stream (the same in every condition).
    """

    model: dict[str, Any]
    loop_config: ClosedLoopConfig
    participant_index: int
    trial: int
    group: str
    participant: TeleoperatorParams
    seed: np.random.SeedSequence


def _run_trial_task(task: _TrialTask) -> TrialResult:
    """Executor task: one trial on a loop of its own (top-level and picklable for spawned workers).

    Nothing is kept between tasks: a trial's result depends on its task
    alone, whichever worker runs it and whatever ran there before.  Building
    the loop is cheap next to the trial it runs: the costly part of the first
    build in a process (compiling the loop's kernels) is not repeated.
    """
    from telesurg.model import model_from_dict
    from telesurg.teleop import ClosedLoop

    loop = ClosedLoop(model_from_dict(task.model), task.loop_config)
    return loop.run_trial(task.participant, task.group, np.random.default_rng(task.seed))


def _trial_tasks(config: AssistanceConfig, plan: StudyPlan, model_dict: dict[str, Any]) -> list[_TrialTask]:
    """Every trial of the study, participant by participant (each in every condition when counterfactual)."""
    modes: tuple[str | None, ...] = GROUPS if config.counterfactual else (None,)
    return [
        _TrialTask(model_dict, config.closed_loop, i, j, plan.groups[i] if m is None else m, plan.participants[i],
                   plan.trial_seeds[i][j])
        for i in range(config.participants)
        for j in range(config.trials)
        for m in modes
    ]


# ============================================================== run
def _model_info(model: ExpertModel) -> dict[str, Any]:
    return {
        "k": {name: int(s.k) for name, s in model.signals_.items()},
        "depth_range_mm": [float(v) for v in model.depth_range_mm_],
        "n_demos": int(model.n_demos_),
        "source": dict(model.source_),
    }


def _participant_mean(rows: Sequence[dict[str, Any]], participant: int, key: str, group: str | None = None) -> float:
    """Mean of metric ``key`` over one participant's trials (in ``group`` only, when given)."""
    return float(np.mean([r[key] for r in rows
                          if r["participant"] == participant and (group is None or r["group"] == group)]))


def _paired(rows: list[dict[str, Any]], n_participants: int) -> dict[str, Any]:
    """Counterfactual analysis: every participant in every condition (participant means)."""
    pm = np.empty((len(GROUPS), n_participants, len(METRICS)))
    for gi, g in enumerate(GROUPS):
        for i in range(n_participants):
            pm[gi, i] = [_participant_mean(rows, i, key, g) for key in METRICS.values()]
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


@dataclass(frozen=True)
class _Statistics:
    """Tables 1-2 and the completion counts of the study's own trials (see :class:`AssistanceResult`)."""

    means: dict[str, dict[str, float]]
    participant_means: dict[str, dict[str, list[float]]]
    kruskal_wallis_tests: dict[str, dict[str, KruskalWallisResult]]
    completion: dict[str, Any]


def _statistics(rows: list[dict[str, Any]], groups: Sequence[str]) -> _Statistics:
    """Participant means, then group means, the exact tests and task completion.

    Parameters
    ----------
    rows : list of dict
        The study's trials (each participant in their own group).
    groups : sequence of str
        Participant ``i``'s group.
    """
    n = len(groups)
    pmeans: dict[str, dict[str, list[float]]] = {g: {key: [] for key in METRICS.values()} for g in GROUPS}
    for i in range(n):
        for key in METRICS.values():
            pmeans[groups[i]][key].append(_participant_mean(rows, i, key))
    means = {g: {key: float(np.mean([r[key] for r in rows if r["group"] == g])) for key in METRICS.values()}
             for g in GROUPS}
    tests: dict[str, dict[str, KruskalWallisResult]] = {"overall": {}}
    for metric, key in METRICS.items():
        tests["overall"][metric] = kruskal_wallis_exact(*[pmeans[g][key] for g in GROUPS])
    for a, b in PAIRS:
        name = f"{a}_vs_{b}"
        tests[name] = {metric: kruskal_wallis_exact(pmeans[a][key], pmeans[b][key]) for metric, key in METRICS.items()}
    completion: dict[str, Any] = {}
    for g in GROUPS:
        members = [i for i in range(n) if groups[i] == g]
        completion[g] = {
            "participants": len(members),
            "participants_completing_every_trial": sum(
                all(r["completed"] for r in rows if r["participant"] == i) for i in members
            ),
            "trials": sum(1 for r in rows if r["group"] == g),
            "trials_completed": sum(1 for r in rows if r["group"] == g and r["completed"]),
        }
    completion["all_participants_completed"] = all(r["completed"] for r in rows)
    return _Statistics(means, pmeans, tests, completion)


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
    under ``if __name__ == "__main__":`` (or pass ``SerialExecutor()``).
    Run times are in ``docs/experiments.md``.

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
    tasks = _trial_tasks(config, plan, model_dict)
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
    st = _statistics(rows, plan.groups)
    seconds["statistics"] = time.perf_counter() - t0
    seconds["total"] = time.perf_counter() - t_start
    return AssistanceResult(
        config=config,
        plan=plan,
        trials=rows,
        trial_results=study_results,
        means=st.means,
        participant_means=st.participant_means,
        kruskal_wallis={name: {m: t.pvalue for m, t in by.items()} for name, by in st.kruskal_wallis_tests.items()},
        kruskal_wallis_tests=st.kruskal_wallis_tests,
        completion=st.completion,
        model_info=_model_info(model),
        counterfactual=counterfactual,
        seconds=seconds,
        executor=repr(executor),
    )
