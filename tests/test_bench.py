"""Every benchmark script under tests/bench/ runs at a tiny size and ends with its one JSON object (the
numbers themselves are the benchmarks' business, not a test's: only their presence and sanity here)."""

from __future__ import annotations

import json
import math
import runpy
import sys
from pathlib import Path

import pytest
import synthetic
from conftest import ROOT

BENCH = ROOT / "tests" / "bench"


def run_bench(name: str, args: list[str], monkeypatch, capsys) -> dict:
    """``python tests/bench/<name> <args>`` in this process; its last stdout line parsed as JSON."""
    monkeypatch.setattr(sys, "argv", [str(BENCH / name), *args])
    try:
        runpy.run_path(str(BENCH / name), run_name="__main__")
    except SystemExit as exc:
        assert exc.code in (None, 0), exc.code
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines, f"{name} printed nothing"
    out = json.loads(lines[-1])
    assert isinstance(out, dict)
    return out


def positive(*values) -> bool:
    return all(isinstance(v, int | float) and math.isfinite(v) and v > 0 for v in values)


@pytest.fixture(scope="module")
def synth(tmp_path_factory) -> Path:
    return synthetic.write_dataset(tmp_path_factory.mktemp("bench") / "sumo", "sumo")


def test_bench_train(synth, monkeypatch, capsys):
    out = run_bench(
        "bench_train.py", ["--root", str(synth), "--steps", "2", "--repeats", "1"], monkeypatch, capsys
    )
    assert out["grid"] == "3x49" and out["batch_size"] == 128 and out["velocity_input"] is True
    assert positive(out["ours_samples_per_s"], out["reference_model_step_samples_per_s"], out["speedup"])
    assert out["speedup"] == pytest.approx(
        out["ours_samples_per_s"] / out["reference_model_step_samples_per_s"], rel=0.01
    )


def test_bench_predict(synth, monkeypatch, capsys):
    args = ["--root", str(synth), "--calls", "3", "--targets", "1,2"]  # the synthetic scenes are small
    out = run_bench("bench_predict.py", args, monkeypatch, capsys)
    assert out["scenes"] >= 1 and "torchscript" in out["backends"] and out["loop_backend"] in out["backends"]
    for rows in out["backends"].values():
        assert set(rows) == {"1", "2"}
        for r in rows.values():
            assert positive(r["median_ms"], r["p99_ms"]) and r["p99_ms"] >= r["median_ms"]
    assert out["predict_max_abs_diff_m"] <= out["target_diff_m"]


def test_bench_convert(monkeypatch, capsys):
    out = run_bench("bench_convert.py", ["--vehicles", "20", "--highd-seconds", "120"], monkeypatch, capsys)
    for source in ("ngsim", "highd"):
        assert positive(out[source]["convert_s"], out[source]["rows_per_s"])
        assert all(n > 0 for n in out[source]["samples"].values())


def test_bench_mpc(monkeypatch, capsys):
    out = run_bench("bench_mpc.py", ["--solves", "3", "--baseline-solves", "1"], monkeypatch, capsys)
    assert out["decision_n_solves"] == 3 and out["n_solves"] == 3 and out["rti_n_steps"] == 3
    assert positive(out["decision_ms_median"], out["control_ms_median"], out["control_rti_ms_median"])
    assert positive(out["baseline_opti_ipopt_ms_median"]) and out["control_fallbacks"] == 0
    assert out["rti_max_input_diff"] < 1e-3  # the RTI beside the converged solve of the same problems
    assert out["branches_n_branched_steps"] == 3 and out["branches_control_fallbacks"] == 0
    assert positive(out["control_branches_ms_median"], out["decision_branches_ms_median"])


def test_bench_record(monkeypatch, capsys):
    out = run_bench(
        "bench_record.py",
        ["--flow", "light", "--duration", "5", "--repeats", "1", "--no-full"],
        monkeypatch,
        capsys,
    )
    assert out["repeats"] == 1
    ratios = {k: v for k, v in out.items() if k.startswith("ratio")}
    assert ratios and positive(*ratios.values())


def test_bench_scaling(tmp_path, monkeypatch, capsys):
    args = ["--densities", "800", "--record-duration", "5", "--record-repeats", "1", "--targets", "1,5"]
    args += ["--steps", "3", "--n-jobs", "1", "--eval-flows", "light", "--eval-seeds", "1001"]
    args += ["--eval-duration", "2", "--eval-repeats", "1", "--out", str(tmp_path / "scaling.png")]
    out = run_bench("bench_scaling.py", args, monkeypatch, capsys)
    assert set(out) >= {"config", "record", "control", "evaluation", "figure"}
    assert (tmp_path / "scaling.png").stat().st_size > 0
    (run,) = out["evaluation"]
    assert run["n_jobs"] == 1 and positive(run["episodes_per_min"], run["cpu_s_per_episode"], run["peak_rss_mb"])
    assert out["episodes_per_min_n_jobs_1"] == run["episodes_per_min"] and "speedup_n_jobs_2" not in out
    assert out["worker_peak_rss_mb"] == run["peak_rss_mb"] > 100  # a Python process with torch and SUMO
    assert run["leader_cpu_s"] > run["busiest_worker_cpu_s"] >= 0  # n_jobs=1: the leader runs the episode


def test_bench_scaling_runs_alternate_and_pool_per_n_jobs():
    bench = runpy.run_path(str(BENCH / "bench_scaling.py"))
    assert bench["eval_order"]([1, 2], 3) == [1, 2, 2, 1, 1, 2]
    rows = [
        {"n_jobs": 1, "episodes": 4, "wall_s": 60.0, "peak_rss_mb": 500.0},
        {"n_jobs": 2, "episodes": 4, "wall_s": 40.0, "peak_rss_mb": 520.0},
        {"n_jobs": 2, "episodes": 4, "wall_s": 20.0, "peak_rss_mb": 510.0},
        {"n_jobs": 1, "episodes": 4, "wall_s": 60.0, "peak_rss_mb": 505.0},
    ]
    assert bench["evaluation_summary"](rows) == {
        "episodes_per_min_n_jobs_1": 4.0,
        "episodes_per_min_n_jobs_2": 8.0,
        "speedup_n_jobs_2": 2.0,
        "worker_peak_rss_mb": 520.0,
    }
    cpu = [(50.0, 10.0), (10.0, 20.0), (10.0, 20.0), (50.0, 10.0)]  # (leader, busiest other process) CPU s
    for r, (leader, busiest) in zip(rows, cpu, strict=True):
        r |= {"leader_cpu_s": leader, "busiest_worker_cpu_s": busiest, "episodes_per_min_cpu_bound": 0.0}
    out = bench["evaluation_summary"](rows)
    assert out["episodes_per_min_cpu_bound_n_jobs_1"] == 4.0 and out["episodes_per_min_cpu_bound_n_jobs_2"] == 8.0
    assert out["speedup_cpu_bound_n_jobs_2"] == 2.0
