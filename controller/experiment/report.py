"""Aggregate finished episodes into ``results.json``, print the comparison table, draw the paper's plots.

Only the episodes of the run that owns ``out_dir`` are aggregated (:mod:`controller.experiment.run`: an
episode file carries the run's id and config digest, and its trace's SHA-256), so ``results.json``,
``traces.csv`` and the plots always describe the same episodes, whatever else the folder holds.
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
from pathlib import Path

import filelock
import numpy as np
import pandas as pd

from controller.experiment.animation import AnimationParams, animate_episode
from controller.experiment.paired import PairedParams, paired_section, paired_table
from controller.experiment.plots import paper_figures, representative_episode, top_down
from controller.experiment.run import AGGREGATE_LOCK, EPISODES_DIR, TRACES_DIR, RunIdentity, read_run
from controller.loop.scoring import score_samples_key
from controller.loop.trace import time_headway
from datagen.files import atomic_write, atomic_write_text
from datagen.road import Road

AGGREGATE_WAIT_S = 120.0
"""s a job waits for another one's aggregation before it gives up on its own (the leader's follows)."""

SUMMARY_KEYS = (
    "mean_speed_mps",
    "distance_m",
    "lane_changes",
    "collisions",
    "min_gap_m",
    "min_ttc_s",
    "rms_jerk_mps3",
    "gap_violation_s",
    "cut_in_gap_violation_s",
    "solver_fallbacks",
    "decision_fallbacks",
    "decision_fallbacks_not_considered",
    "decision_fallbacks_no_admissible_lane",
    "decision_fallbacks_lp_infeasible",
    "phantom_brakes",
    "envelope_exceedance_1s",
    "envelope_exceedance_2s",
    "envelope_exceedance_3s",
    "envelope_exceedance_4s",
    "envelope_exceedance_5s",
    "anticipation_s_median",
    "anticipation_false_alarm_rate",
    "prediction_fallbacks",
    "step_ms_median",
    "step_ms_p99",
    "realtime_factor",
)

COUNT_KEYS = (
    "decision_fallbacks",
    "decision_fallbacks_not_considered",
    "decision_fallbacks_no_admissible_lane",
    "decision_fallbacks_lp_infeasible",
    "phantom_brakes",
    "collisions_by_ego",
    "collisions_by_log",
)
"""Per-episode counts a policy's summary totals over its episodes (docs/evaluation.md, Metrics)."""

SAFETY_POOLING = {
    "rear_min_gap_m": min,
    "rear_min_ttc_s": min,
    "rear_min_gap_after_lc_m": min,
    "rear_min_ttc_after_lc_s": min,
    "imposed_decel_max_mps2": max,
    "imposed_hard_brakes": sum,
    "hard_brakes": sum,
    "lane_change_aborts": sum,
}
"""How a policy's summary pools the episodes' safety keys (the headway is pooled over every step)."""

EVENT_POOLING = {
    "hard_brake_max_mps2": max,
    "reaction_counted": sum,
    "reaction_excluded": sum,
    "reaction_none": sum,
    "event_missed": sum,
}
"""How a policy's summary pools a scenario's event keys (docs/scenarios.md, Metrics); ``reaction_time_s`` and
``reaction_to_crossing_s`` are the medians over the episodes' counted events."""


def _load_episodes(out_dir: Path, run: RunIdentity | None) -> tuple[dict[str, dict], list[str]]:
    """The episode records of ``run`` by name (every readable one without a run), and the names of the
    files left out (another run's, or unreadable)."""
    eps, other = {}, []
    for p in sorted((out_dir / EPISODES_DIR).glob("*.json")):
        try:
            rec = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            other.append(p.name)
            continue
        if run is None or (run.owns(rec) and p.stem in run.episodes):
            eps[p.stem] = rec
        else:
            other.append(p.name)
    return eps, other


def _load_traces(out_dir: Path, episodes: dict[str, dict]) -> pd.DataFrame:
    """The traces of ``episodes``: each the file its record names by SHA-256 (a record without the key, from
    a folder without a run, takes the file there is; one with ``trace_sha256: null`` has no trace)."""
    frames = []
    for name, rec in episodes.items():
        p = out_dir / TRACES_DIR / f"{name}.csv"
        if not p.is_file():
            continue
        data = p.read_bytes()
        if "trace_sha256" in rec and rec["trace_sha256"] != hashlib.sha256(data).hexdigest():
            continue  # a trace the record did not describe (an interrupted rewrite of this episode)
        df = pd.read_csv(p)
        df.insert(0, "episode", name)
        frames.append(df)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def _float(v) -> float:
    return float(v)  # episode files store non-finite values as strings ("inf", "nan")


def summarize_policy(episodes: list[dict], traces: pd.DataFrame, policy: str) -> dict | None:
    """Pool one policy's finished episodes: totals for counts, minima for the safety margins,
    distance over time for the speed, pooled per-step figures for jerk and latency."""
    done = [
        e["policies"][policy]
        for e in episodes
        if policy in e["policies"] and not e["policies"][policy].get("failed")
    ]
    if not done:
        return None
    tr = traces[traces["policy"] == policy] if len(traces) else traces
    duration = sum(_float(d.get("travel_s", d["duration_s"])) for d in done)
    distance = sum(_float(d["distance_m"]) for d in done)
    out = {
        "episodes": len(done),
        "mean_speed_mps": distance / duration if duration else math.nan,
        "distance_m": distance,
        "lane_changes": int(sum(d["lane_changes"] for d in done)),
        "collisions": int(sum(d["collisions"] for d in done)),
        "min_gap_m": min(_float(d["min_gap_m"]) for d in done),
        "min_ttc_s": min(_float(d["min_ttc_s"]) for d in done),
        "gap_violation_s": float(sum(_float(d["gap_violation_s"]) for d in done)),
        "cut_in_gap_violation_s": float(sum(_float(d["cut_in_gap_violation_s"]) for d in done)),
        "solver_fallbacks": int(sum(d["solver_fallbacks"] for d in done)),
        "prediction_fallbacks": int(sum(d["prediction_fallbacks"] for d in done)),
        "realtime_factor": float(np.mean([_float(d["realtime_factor"]) for d in done])),
    }
    rmse_keys = {
        k for d in done for k in d if k.startswith(("prediction_rmse_", "baseline_prediction_rmse_"))
    }
    for key in COUNT_KEYS:
        vals = [int(d[key]) for d in done if key in d]
        out[key] = int(sum(vals)) if vals else math.nan
    for key in sorted({k for d in done for k in d if k.startswith("envelope_exceedance_")}):
        n_key = key.replace("envelope_exceedance_", "envelope_samples_")
        n = np.array([d.get(n_key, 0) for d in done], dtype=float)
        r = np.array([_float(d.get(key, "nan")) for d in done])
        ok = n > 0  # pooled over the episodes' samples
        out[key] = float(np.sum(r[ok] * n[ok]) / np.sum(n[ok])) if ok.any() else math.nan
        out[n_key] = int(n.sum())
    for key in sorted(rmse_keys):  # pooled over episodes
        n_key = score_samples_key(key)
        n = np.array([d.get(n_key, 0) for d in done], dtype=float)
        r = np.array([_float(d.get(key, "nan")) for d in done])
        ok = n > 0
        out[key] = float(np.sqrt(np.sum(r[ok] ** 2 * n[ok]) / np.sum(n[ok]))) if ok.any() else math.nan
        out[n_key] = int(n.sum())
    out |= _pool_anticipation(done)
    out |= _pool_safety(done, tr)
    out |= _pool_events(done)
    if len(tr):
        jerk = tr.groupby("episode")["jerk"].apply(lambda s: s.iloc[1:]).to_numpy()
        out["rms_jerk_mps3"] = float(np.sqrt(np.mean(jerk**2))) if len(jerk) else 0.0
        out["step_ms_median"] = float(tr["step_ms"].median())
        out["step_ms_p99"] = float(tr["step_ms"].quantile(0.99))
    else:
        out["rms_jerk_mps3"] = float(np.mean([_float(d["rms_jerk_mps3"]) for d in done]))
        out["step_ms_median"] = float(np.median([_float(d["step_ms_median"]) for d in done]))
        out["step_ms_p99"] = float(np.max([_float(d["step_ms_p99"]) for d in done]))
    return out


def _pool_anticipation(done: list[dict]) -> dict:
    """The lane-change anticipation over a policy's episodes (:mod:`controller.loop.anticipation`): the
    median over every lane change of every episode, the false alarms over every lane-keeping sample (NaN
    where none was predicted: the ``sumo`` policy, or episodes from before the metric)."""
    antic = [float(a) for d in done for a in d.get("anticipation_s", [])]
    n_keep = np.array([d.get("anticipation_samples_keep", 0) for d in done], dtype=float)
    rate = np.array([_float(d.get("anticipation_false_alarm_rate", "nan")) for d in done])
    ok = n_keep > 0
    return {
        "anticipation_s_median": float(np.median(antic)) if antic else math.nan,
        "anticipation_false_alarm_rate": float(np.sum(rate[ok] * n_keep[ok]) / np.sum(n_keep[ok]))
        if ok.any()
        else math.nan,
        "anticipation_samples_lane_changes": len(antic),
        "anticipation_samples_keep": int(n_keep.sum()),
    }


def _pool_safety(done: list[dict], tr: pd.DataFrame) -> dict:
    """The safety keys of a policy's summary: extremes and totals over its episodes (NaN where no
    episode has the key: an episode without a lane change has no after-lane-change minimum), the time
    headway's median and 5th percentile over every step with a leader."""
    out = {}
    for key, pool in SAFETY_POOLING.items():
        vals = [_float(d[key]) for d in done if key in d and not math.isnan(_float(d[key]))]
        if not vals:
            out[key] = math.nan
        else:
            out[key] = int(pool(vals)) if pool is sum else float(pool(vals))
    headway = time_headway(tr["leader_gap"], tr["speed"]) if len(tr) and "leader_gap" in tr else np.array([])
    if len(headway):
        out["time_headway_s_median"] = float(np.median(headway))
        out["time_headway_s_p5"] = float(np.percentile(headway, 5))
    else:
        for key in ("time_headway_s_median", "time_headway_s_p5"):
            vals = [_float(d[key]) for d in done if key in d]
            out[key] = float(np.nanmedian(vals)) if vals and not np.all(np.isnan(vals)) else math.nan
    return out


def _pool_events(done: list[dict]) -> dict:
    """A scenario's event keys over a policy's episodes (none where no episode had a scenario)."""
    if not any("reaction_time_s" in d for d in done):
        return {}
    out = {}
    for key, pool in EVENT_POOLING.items():
        vals = [_float(d[key]) for d in done if key in d and not math.isnan(_float(d[key]))]
        out[key] = (int(pool(vals)) if pool is sum else float(pool(vals))) if vals else math.nan
    for key in ("reaction_time_s", "reaction_to_crossing_s"):
        times = [_float(d[key]) for d in done if key in d]
        times = [t for t in times if math.isfinite(t)]
        out[key] = float(np.median(times)) if times else math.nan
    return out


def scenario_sections(
    episodes: list[dict], traces: pd.DataFrame, policies: list[str], paired: PairedParams | None
) -> dict:
    """``{scenario: {"summary": {policy: summary}, "paired": ...}}`` over the episodes that ran a scenario
    (empty when none did)."""
    names = sorted({e["scenario"] for e in episodes if "scenario" in e})
    out = {}
    for name in names:
        eps = [e for e in episodes if e.get("scenario") == name]
        keys = {episode_name_of(e) for e in eps}
        tr = traces[traces["episode"].isin(keys)] if len(traces) else traces
        section = {"summary": {p: summarize_policy(eps, tr, p) for p in policies}}
        if paired is not None:
            section["paired"] = paired_section(eps, policies, paired)
        out[name] = section
    return out


def episode_name_of(record: dict) -> str:
    """The episode file name of a record (``controller.experiment.config.episode_name``)."""
    base = f"{record['flow']}_s{record['seed']}"
    return f"{record['scenario']}_{base}" if "scenario" in record else base


def scenario_table(sections: dict) -> str:
    """Markdown: per scenario and policy, the figures of docs/scenarios.md, Results."""
    cols = [
        ("collisions", "coll", "{}"),
        ("min_gap_m", "min gap m", "{:.1f}"),
        ("min_ttc_s", "min TTC s", "{:.1f}"),
        ("rear_min_gap_m", "rear gap m", "{:.1f}"),
        ("rear_min_ttc_s", "rear TTC s", "{:.1f}"),
        ("gap_violation_s", "gap<2b s", "{:.1f}"),
        ("cut_in_gap_violation_s", "cut-in s", "{:.1f}"),
        ("hard_brake_max_mps2", "hardest brake m/s2", "{:.2f}"),
        ("lane_change_aborts", "LC aborts", "{}"),
        ("reaction_time_s", "reaction s", "{:+.1f}"),
        ("reaction_to_crossing_s", "to crossing s", "{:+.1f}"),
        ("reaction_counted", "counted", "{}"),
        ("reaction_excluded", "excluded", "{}"),
        ("reaction_none", "no reaction", "{}"),
        ("event_missed", "no event", "{}"),
        ("mean_speed_mps", "speed m/s", "{:.2f}"),
    ]
    lines = []
    for name, section in sections.items():
        table = _table(section["summary"], cols).splitlines()
        if not lines:
            lines += ["| scenario " + table[0], "|---" + table[1]]
        lines += [f"| {name} " + row for row in table[2:]]
    return "\n".join(lines)


def safety_table(summary: dict) -> str:
    """Markdown: the two-sided safety figures per policy (docs/evaluation.md, Metrics)."""
    cols = [
        ("min_gap_m", "lead gap m", "{:.1f}"),
        ("min_ttc_s", "lead TTC s", "{:.1f}"),
        ("rear_min_gap_m", "rear gap m", "{:.1f}"),
        ("rear_min_ttc_s", "rear TTC s", "{:.1f}"),
        ("rear_min_gap_after_lc_m", "LC rear gap m", "{:.1f}"),
        ("rear_min_ttc_after_lc_s", "LC rear TTC s", "{:.1f}"),
        ("imposed_decel_max_mps2", "imposed decel m/s2", "{:.2f}"),
        ("imposed_hard_brakes", "imposed hard", "{}"),
        ("hard_brakes", "hard brakes", "{}"),
        ("phantom_brakes", "phantom brakes", "{}"),
        ("time_headway_s_median", "headway s", "{:.2f}"),
        ("time_headway_s_p5", "headway p5 s", "{:.2f}"),
        ("lane_change_aborts", "LC aborts", "{}"),
    ]
    return _table(summary, cols)


def _table(summary: dict, cols: list[tuple[str, str, str]]) -> str:
    head = "| policy | episodes | " + " | ".join(c[1] for c in cols) + " |"
    lines = [head, "|" + "---|" * (len(cols) + 2)]
    for pol, s in summary.items():
        if s is None:
            lines.append(f"| {pol} | failed | " + " | ".join("-" for _ in cols) + " |")
            continue
        cells = [c[2].format(s[c[0]]) if c[0] in s and np.isfinite(_float(s[c[0]])) else "-" for c in cols]
        lines.append(f"| {pol} | {s['episodes']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def comparison_table(summary: dict) -> str:
    cols = [
        ("mean_speed_mps", "speed m/s", "{:.2f}"),
        ("distance_m", "dist m", "{:.0f}"),
        ("lane_changes", "LC", "{}"),
        ("collisions", "coll", "{}"),
        ("min_gap_m", "min gap m", "{:.1f}"),
        ("min_ttc_s", "min TTC s", "{:.1f}"),
        ("rms_jerk_mps3", "jerk rms", "{:.2f}"),
        ("gap_violation_s", "gap<2b s", "{:.1f}"),
        ("cut_in_gap_violation_s", "cut-in s", "{:.1f}"),
        ("solver_fallbacks", "solver fb", "{}"),
        ("decision_fallbacks", "decision fb", "{}"),
        ("decision_fallbacks_not_considered", "fb not considered", "{}"),
        ("prediction_fallbacks", "pred fb", "{}"),
        ("prediction_rmse_1s_m", "pred 1 s m", "{:.2f}"),
        ("baseline_prediction_rmse_1s_m", "FT 1 s m", "{:.2f}"),
        ("prediction_rmse_5s_m", "pred 5 s m", "{:.2f}"),
        ("baseline_prediction_rmse_5s_m", "FT 5 s m", "{:.2f}"),
        ("anticipation_s_median", "LC anticipation s", "{:.1f}"),
        ("anticipation_false_alarm_rate", "LC false alarms", "{:.3f}"),
        ("step_ms_median", "step ms", "{:.1f}"),
        ("step_ms_p99", "p99 ms", "{:.1f}"),
        ("realtime_factor", "RT x", "{:.1f}"),
    ]
    return _table(summary, cols)


PREDICTION_HORIZONS_S = (1, 2, 3, 4, 5)
"""The horizons of :func:`prediction_table` (conf/evaluate.yaml ``loop.score_horizons_frames``)."""


def prediction_table(summary: dict) -> str:
    """In-loop prediction accuracy per horizon (docs/evaluation.md, In-loop prediction accuracy): each MPC
    policy's predictor and frozen time on the very same targets and steps, longitudinal and lateral RMSE (m)
    and their ratio."""
    lines = [
        "| policy | horizon | lon m | FT lon m | lon / FT | lat m | FT lat m | samples |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for pol, s in summary.items():
        if not s or not s.get(f"prediction_samples_{PREDICTION_HORIZONS_S[0]}s"):
            continue  # a policy without a predictor (sumo) or with nothing predicted
        for h in PREDICTION_HORIZONS_S:
            keys = (f"prediction_rmse_lon_{h}s_m", f"baseline_prediction_rmse_lon_{h}s_m")
            if keys[0] not in s:
                continue
            lon, ft_lon = (_float(s.get(k, "nan")) for k in keys)
            lat = _float(s.get(f"prediction_rmse_lat_{h}s_m", "nan"))
            ft_lat = _float(s.get(f"baseline_prediction_rmse_lat_{h}s_m", "nan"))
            ratio = lon / ft_lon if ft_lon > 0 else math.nan
            cells = [f"{v:.3f}" if np.isfinite(v) else "-" for v in (lon, ft_lon)]
            cells += [f"{ratio:.2f}" if np.isfinite(ratio) else "-"]
            cells += [f"{v:.3f}" if np.isfinite(v) else "-" for v in (lat, ft_lat)]
            lines.append(f"| {pol} | {h} s | " + " | ".join(cells) + f" | {s.get(f'prediction_samples_{h}s', 0)} |")
    return "\n".join(lines)


def aggregate(
    out_dir: Path,
    policies: list[str],
    plots: bool = True,
    quiet: bool = False,
    figures_dir: str | Path | None = None,
    road: Road | None = None,
    ego_size: tuple[float, float] | None = None,
    run: RunIdentity | None = None,
    animation: AnimationParams | None = None,
    paired: PairedParams | None = None,
) -> dict:
    """Pool the finished episodes of ``run`` (default: the run that owns ``out_dir``; every episode when
    the folder has no run) into ``results.json`` (and ``traces.csv``); with ``paired``, add the paired
    statistics of its policy pairs (``results.json`` "paired"); with ``plots``, draw the figures on
    ``road`` with the ego's ``ego_size`` (length, width) and, given ``animation``, animate the plotted
    episode's lane changes; copied to ``figures_dir`` when given (the animation as a GIF of its first
    ``animation.figures_lane_changes``); unless ``quiet``, print the comparison tables."""
    if plots and (road is None or ego_size is None):
        raise ValueError("aggregate: plots=True needs the road and the ego's (length, width)")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with filelock.FileLock(str(out_dir / AGGREGATE_LOCK), timeout=AGGREGATE_WAIT_S, thread_local=False):
        return _aggregate(
            out_dir,
            policies,
            plots,
            quiet,
            figures_dir,
            road,
            ego_size,
            run or read_run(out_dir),
            animation,
            paired,
        )


def _report_tables(results: dict, paired: PairedParams | None) -> list[str]:
    """The report's tables: per policy, safety, prediction, per scenario and the paired differences."""
    summary, sections = results["summary"], results.get("scenarios")
    tables = [comparison_table(summary), safety_table(summary), prediction_table(summary)]
    if sections:
        tables.append("per scenario (README, Scenarios)\n\n" + scenario_table(sections))
    if results.get("paired"):
        tables.append(
            f"paired differences per episode (same flow and seed): mean [{paired.ci_key} bootstrap] "
            "(Wilcoxon signed-rank p, episodes)\n\n" + paired_table(results["paired"], paired.ci_key)
        )
    return tables


def _write_report(out_dir: Path, results: dict, traces: pd.DataFrame) -> None:
    """results.json and traces.csv (every episode's trace), each atomically; no traces.csv without traces."""
    atomic_write_text(out_dir / "results.json", json.dumps(results, indent=2, default=str) + "\n")
    if len(traces):
        atomic_write(out_dir / "traces.csv", lambda tmp: traces.to_csv(tmp, index=False, float_format="%.6g"))
    elif (out_dir / "traces.csv").exists():
        (out_dir / "traces.csv").unlink()


def _plot_report(
    out_dir: Path,
    traces: pd.DataFrame,
    road: Road | None,
    ego_size: tuple[float, float] | None,
    animation: AnimationParams | None,
    figures_dir: str | Path | None,
    tables: list[str],
) -> None:
    """The paper's figures, the top-down view and the animation in ``out_dir``; with ``figures_dir`` the
    copies shown in the README and docs/evaluation.md, and ``comparison.md`` (the tables) there."""
    figs = paper_figures(traces, out_dir, road)
    td = top_down(traces, out_dir, road, ego_size)
    episode = representative_episode(traces)
    if animation is not None:
        animate_episode(out_dir, episode, road, ego_size, animation)
    if not figures_dir:
        return
    fdir = Path(figures_dir)  # the copies the README and docs show (suite=full)
    fdir.mkdir(parents=True, exist_ok=True)
    for p in [*figs, td]:
        if p is not None:
            shutil.copyfile(p, fdir / p.name)
    (fdir / "comparison.md").write_text("\n\n".join(tables) + "\n")
    if animation is not None:
        lc = animation.figures_lane_changes
        animate_episode(out_dir, episode, road, ego_size, animation, fdir / "lane_changes.gif", lc)


def _aggregate(
    out_dir: Path,
    policies: list[str],
    plots: bool,
    quiet: bool,
    figures_dir: str | Path | None,
    road: Road | None,
    ego_size: tuple[float, float] | None,
    run: RunIdentity | None,
    animation: AnimationParams | None,
    paired: PairedParams | None,
) -> dict:
    by_name, left_out = _load_episodes(out_dir, run)
    episodes = list(by_name.values())
    traces = _load_traces(out_dir, by_name)
    summary = {p: summarize_policy(episodes, traces, p) for p in policies}
    failed = [
        {"flow": e["flow"], "seed": e["seed"], "policy": p, "reason": r["reason"]}
        for e in episodes
        for p, r in e["policies"].items()
        if r.get("failed")
    ]
    results = {"summary": summary, "episodes": episodes, "failed": failed}
    if run is not None:
        results["run"] = {
            "run_id": run.run_id,
            "config_digest": run.config_digest,
            "attempt": run.attempt,
        }
        results["missing"] = [n for n in run.episodes if n not in by_name]
    if left_out:
        results["left_out"] = left_out
    if paired is not None:
        results["paired"] = paired_section(episodes, policies, paired)
    sections = scenario_sections(episodes, traces, policies, paired)
    if sections:
        results["scenarios"] = sections
    tables = _report_tables(results, paired)
    _write_report(out_dir, results, traces)
    if plots and len(traces):
        _plot_report(out_dir, traces, road, ego_size, animation, figures_dir, tables)
    if not quiet:
        print(f"{len(episodes)} episode(s) in {out_dir}/results.json")
        print("\n\n".join(tables))
        for f in failed:
            print(f"failed: {f['flow']} seed {f['seed']} {f['policy']}: {f['reason']}")
    return results
