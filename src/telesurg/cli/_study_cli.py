"""``telesurg experiment assistance``: the paper's Experiment 2, the simulated novice study (Tables 1-2, Fig. 8).

Importing this module registers the command on the ``experiment`` sub-app of
:mod:`telesurg.cli._experiment` (that module imports this one);
:func:`register` does the same on any other typer app.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from telesurg.cli._common import emit, err_console
from telesurg.cli._experiment import _executor, _progress, _save, experiment_app
from telesurg.errors import ConfigError

__all__ = ["assistance", "register"]

_err = err_console


def assistance(
    participants: Annotated[int, typer.Option("--participants", min=3, help="Simulated novices (3 groups).")] = 15,
    trials: Annotated[int, typer.Option("--trials", min=1, help="Trials per participant.")] = 5,
    seed: Annotated[int, typer.Option("--seed", min=0, help="Seed of the study.")] = 2016,
    out: Annotated[Path, typer.Option("--out", help="Folder for the JSON, figures and report.")] = Path("telesurg-out"),
    demos: Annotated[Path | None, typer.Option("--demos", help="Fit the expert model on these demonstrations (CSV).")]
    = None,
    model: Annotated[Path | None, typer.Option("--model", help="Use this expert model (JSON).")] = None,
    workers: Annotated[int | None, typer.Option("--workers", min=1, help="Local worker processes (default: CPUs).")]
    = None,
    dask: Annotated[str | None, typer.Option("--dask", help="Run on a Dask cluster: scheduler ADDRESS.")] = None,
    counterfactual: Annotated[bool, typer.Option("--counterfactual",
                                                 help="Also run every participant in every condition (3x time).")]
    = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")] = False,
) -> None:
    """Experiment 2 (section 3.2): novices with no haptic feedback (NA), force reflection (HA) or PEDA."""
    from telesurg.experiments import AssistanceConfig, run_assistance
    from telesurg.report import assistance_section

    if demos is not None and model is not None:
        raise ConfigError("give at most one of --demos and --model")
    expert = None
    if model is not None:
        from telesurg.model import ExpertModel

        expert = ExpertModel.load(str(model))
    elif demos is not None:
        from telesurg.data import read_csv
        from telesurg.model import ExpertModel

        expert = ExpertModel().fit(read_csv(demos))
    cfg = AssistanceConfig(participants=participants, trials=trials, seed=seed, expert_model=expert,
                           counterfactual=counterfactual)
    ex = _executor(workers, dask)
    t0 = time.perf_counter()
    with _progress("assistance", as_json) as cb:
        result = run_assistance(cfg, executor=ex, progress=cb)  # the study's seed: cfg.seed
    result.seconds["total"] = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    full = result.to_dict()
    full["files"] = _save(out, "assistance", "telesurg: haptic assistance experiment", full,
                          lambda: assistance_section(result, out))
    emit(full, as_json, lambda: _print(result, full))


def _print(result: Any, summary: dict[str, Any]) -> None:
    from rich.table import Table

    t1 = Table("metric", "NA", "HA", "PEDA", "p exact", title="Table 1: group means (paper in brackets)")
    for r in result.table1():
        t1.add_row(r["metric"], *(f"{r[g]:.2f} ({r[g + '_paper']:g})" for g in ("NA", "HA", "PEDA")),
                   f"{r['p']:.4f} ({r['p_paper']:g})")
    t2 = Table("comparison", "PD", "PF", "DV", title="Table 2: exact Kruskal-Wallis p, participant means (paper)")
    for r in result.table2():
        t2.add_row(r["comparison"], *(f"{r[m]:.4f} ({r[m + '_paper']:g})" for m in ("PD", "PF", "DV")))
    console = Console()
    console.print(t1)
    console.print(t2)
    if result.counterfactual is not None:
        t3 = Table("paired difference", "PD (mm)", "PF (N)", "DV (mm)", title="Counterfactual: same participants")
        for name, by in result.counterfactual["paired"].items():
            t3.add_row(name.replace("_vs_", " - "), *(f"{by[m]['mean']:+.2f} ± {by[m]['se']:.2f}"
                                                      for m in ("PD", "PF", "DV")))
        console.print(t3)
    done = "all" if result.completion["all_participants_completed"] else "NOT all"
    _err.print(f"{done} participants completed every trial; wrote {summary['files']['json']} and "
               f"{summary['files']['report']} ({result.seconds.get('total', 0.0):.0f} s)")


def register(app: typer.Typer) -> None:
    """Add the ``assistance`` command to a typer app.

    Parameters
    ----------
    app : typer.Typer
        An ``experiment`` group.
    """
    app.command("assistance")(assistance)


register(experiment_app)
