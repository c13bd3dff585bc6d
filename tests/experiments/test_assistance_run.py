"""Experiment 2 end to end (small): the run, its JSON contract, the report section and the command."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from telesurg.cli import main
from telesurg.experiments import AssistanceConfig, AssistanceResult, ProcessExecutor, run_assistance
from telesurg.experiments._novice_study import GROUPS, _run_trial_task, _TrialTask
from telesurg.model import ExpertModel, model_to_dict
from telesurg.report import assistance_section, write_html

SMOKE = {"participants": 6, "trials": 2, "seed": 3}


@pytest.fixture(scope="module")
def smoke(expert_model: ExpertModel) -> AssistanceResult:
    """6 participants x 2 trials on two worker processes."""
    return run_assistance(AssistanceConfig(**SMOKE, expert_model=expert_model), executor=ProcessExecutor(2))


def test_smoke_run_has_finite_metrics_and_the_json_contract(smoke: AssistanceResult) -> None:
    d = smoke.to_dict()
    text = json.dumps(d, allow_nan=False)  # strict JSON
    assert json.loads(text)["means"].keys() == set(GROUPS)
    assert len(d["trials"]) == SMOKE["participants"] * SMOKE["trials"]
    for row in d["trials"]:
        assert {"participant", "group", "trial", "PD_mm", "PF_N", "DV_mm"} <= set(row)
        assert row["group"] in GROUPS
        assert all(math.isfinite(row[k]) and row[k] > 0 for k in ("PD_mm", "PF_N", "DV_mm"))
        assert row["completed"]
    for g in GROUPS:
        assert set(d["means"][g]) == {"PD_mm", "PF_N", "DV_mm"}
        mine = [r["PD_mm"] for r in d["trials"] if r["group"] == g]
        assert d["means"][g]["PD_mm"] == pytest.approx(np.mean(mine))
    kw = d["kruskal_wallis"]
    assert set(kw) == {"overall", "HA_vs_NA", "PEDA_vs_NA", "PEDA_vs_HA"}
    for by in kw.values():
        assert set(by) == {"PD", "PF", "DV"}
        assert all(0.0 < p <= 1.0 for p in by.values())
    assert d["completion"]["all_participants_completed"]
    assert d["kruskal_wallis_tests"]["overall"]["PD"]["n_assignments"] == 90  # C(6; 2, 2, 2)


def test_results_do_not_depend_on_the_executor(smoke: AssistanceResult, expert_model: ExpertModel) -> None:
    plan = smoke.plan
    i = 4
    task = _TrialTask(model_to_dict(expert_model), smoke.config.closed_loop, i, 1, plan.groups[i],
                      plan.participants[i], plan.trial_seeds[i][1])
    here = _run_trial_task(task).metrics()
    there = next(r for r in smoke.trials if r["participant"] == i and r["trial"] == 1)
    for key in ("PD_mm", "PF_N", "DV_mm", "duration_s"):
        assert here[key] == there[key]


def test_report_section(smoke: AssistanceResult, tmp_path: Path) -> None:
    section = assistance_section(smoke, tmp_path)
    assert len(section.figures) == 2
    for rel, _ in section.figures:
        assert (tmp_path / rel).stat().st_size > 10_000
    assert [len(t.rows) for t in section.tables[:3]] == [3, 3, 3]
    report = write_html(tmp_path / "report.html", "test", [section])
    html = report.read_text(encoding="utf-8")
    assert "Table 1" in html and "49.44" in html  # the paper's numbers side by side


def test_command_line(expert_model: ExpertModel, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                      monkeypatch: pytest.MonkeyPatch) -> None:
    model = tmp_path / "model.json"
    expert_model.save(str(model))
    out = tmp_path / "out"
    monkeypatch.setattr(sys, "argv", ["telesurg", "experiment", "assistance", "--participants", "3", "--trials", "1",
                                      "--model", str(model), "--workers", "1", "--out", str(out), "--json"])
    code = 0
    try:
        main()
    except SystemExit as exc:  # typer exits 0 on success
        code = int(exc.code or 0)
    stdout, _ = capsys.readouterr()
    assert code == 0
    obj = json.loads(stdout)
    assert {"means", "trials", "kruskal_wallis"} <= set(obj)
    assert len(obj["trials"]) == 3
    assert (out / "assistance.json").exists() and (out / "fig8_assistance.png").exists()
    # bad input: one line, status 2
    monkeypatch.setattr(sys, "argv", ["telesurg", "experiment", "assistance", "--model", str(model),
                                      "--demos", str(model), "--out", str(out)])
    with pytest.raises(SystemExit) as exc_info:
        main()
    assert exc_info.value.code == 2
    assert "at most one of --demos and --model" in capsys.readouterr().err
