"""Aggregate finished episodes into ``results.json``, print the comparison table, draw the paper's plots."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pandas as pd

from controller.experiment.plots import paper_figures, top_down
from controller.loop.episode import score_samples_key
from datagen.files import atomic_write, atomic_write_text
from datagen.road import Road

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
    "prediction_fallbacks",
    "step_ms_median",
    "step_ms_p99",
    "realtime_factor",
)


def _load_episodes(out_dir: Path) -> list[dict]:
    eps = []
    for p in sorted((out_dir / "episodes").glob("*.json")):
        try:
            eps.append(json.loads(p.read_text()))
        except json.JSONDecodeError:
            continue
    return eps


def _load_traces(out_dir: Path) -> pd.DataFrame:
    frames = []
    for p in sorted((out_dir / "traces").glob("*.csv")):
        df = pd.read_csv(p)
        df.insert(0, "episode", p.stem)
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
    for key in sorted(rmse_keys):  # pooled over episodes
        n_key = score_samples_key(key)
        n = np.array([d.get(n_key, 0) for d in done], dtype=float)
        r = np.array([_float(d.get(key, "nan")) for d in done])
        ok = n > 0
        out[key] = float(np.sqrt(np.sum(r[ok] ** 2 * n[ok]) / np.sum(n[ok]))) if ok.any() else math.nan
        out[n_key] = int(n.sum())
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
        ("prediction_fallbacks", "pred fb", "{}"),
        ("prediction_rmse_1s_m", "pred 1 s m", "{:.2f}"),
        ("baseline_prediction_rmse_1s_m", "FT 1 s m", "{:.2f}"),
        ("prediction_rmse_5s_m", "pred 5 s m", "{:.2f}"),
        ("baseline_prediction_rmse_5s_m", "FT 5 s m", "{:.2f}"),
        ("step_ms_median", "step ms", "{:.1f}"),
        ("step_ms_p99", "p99 ms", "{:.1f}"),
        ("realtime_factor", "RT x", "{:.1f}"),
    ]
    head = "| policy | episodes | " + " | ".join(c[1] for c in cols) + " |"
    sep = "|" + "---|" * (len(cols) + 2)
    lines = [head, sep]
    for pol, s in summary.items():
        if s is None:
            lines.append(f"| {pol} | failed | " + " | ".join("-" for _ in cols) + " |")
            continue
        cells = [c[2].format(s[c[0]]) if c[0] in s and np.isfinite(_float(s[c[0]])) else "-" for c in cols]
        lines.append(f"| {pol} | {s['episodes']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


PREDICTION_HORIZONS_S = (1, 2, 3, 4, 5)
"""The horizons of :func:`prediction_table` (conf/evaluate.yaml ``loop.score_horizons_frames``)."""


def prediction_table(summary: dict) -> str:
    """In-loop prediction accuracy per horizon (README, Closed loop): each MPC policy's predictor and frozen
    time on the very same targets and steps, longitudinal and lateral RMSE (m) and their ratio."""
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
) -> dict:
    """Pool every finished episode of ``out_dir`` into ``results.json`` (and ``traces.csv``); with
    ``plots``, draw the figures on ``road`` with the ego's ``ego_size`` (length, width), copied to
    ``figures_dir`` when given; unless ``quiet``, print the comparison table."""
    if plots and (road is None or ego_size is None):
        raise ValueError("aggregate: plots=True needs the road and the ego's (length, width)")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    episodes = _load_episodes(out_dir)
    traces = _load_traces(out_dir)
    summary = {p: summarize_policy(episodes, traces, p) for p in policies}
    failed = [
        {"flow": e["flow"], "seed": e["seed"], "policy": p, "reason": r["reason"]}
        for e in episodes
        for p, r in e["policies"].items()
        if r.get("failed")
    ]
    results = {"summary": summary, "episodes": episodes, "failed": failed}
    atomic_write_text(out_dir / "results.json", json.dumps(results, indent=2, default=str) + "\n")
    if len(traces):
        atomic_write(out_dir / "traces.csv", lambda tmp: traces.to_csv(tmp, index=False, float_format="%.6g"))
    if plots and len(traces):
        figs = paper_figures(traces, out_dir, road)
        td = top_down(traces, out_dir, road, ego_size)
        if figures_dir:  # the README's copies (suite=full)
            fdir = Path(figures_dir)
            fdir.mkdir(parents=True, exist_ok=True)
            for p in [*figs, td]:
                if p is not None:
                    shutil.copyfile(p, fdir / p.name)
            (fdir / "comparison.md").write_text(
                comparison_table(summary) + "\n\n" + prediction_table(summary) + "\n"
            )
    if not quiet:
        print(f"{len(episodes)} episode(s) in {out_dir}/results.json")
        print(comparison_table(summary))
        print(prediction_table(summary))
        for f in failed:
            print(f"failed: {f['flow']} seed {f['seed']} {f['policy']}: {f['reason']}")
    return results
