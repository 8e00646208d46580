"""The prediction settings sweep (docs/prediction.md, The sweep that chose the default; conf/sweep.yaml).

``python -m controller.experiment.sweep [--only NAME,...] [OVERRIDE ...]`` runs ``controller/evaluate.py``
once per setting of conf/sweep.yaml on the same flows, seeds and duration (``out_dir/<setting>``, resumed
where a run stopped; OVERRIDEs go to every run, e.g. ``control.scheme=rti``) and, with ``scenarios:
true``, once with ``suite=scenarios`` (``out_dir/scenarios/<setting>``), then writes
``out_dir/sweep.json`` and ``out_dir/sweep.md``: per setting and policy the closed-loop summary, the
paired ``cslstm - frozen_time`` mean speed, each policy paired against the same policy under the
reference setting, the scenarios' keys per scenario, and the setting the rule in conf/sweep.yaml picks.
A setting whose run failed is reported as missing; the others are kept.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

from omegaconf import OmegaConf

from controller.experiment.paired import compare_runs, paired_section, report_params
from datagen.files import atomic_write_text

ROOT = Path(__file__).resolve().parents[2]
COLUMNS = (
    ("mean_speed_mps", "speed m/s", "{:.2f}"),
    ("lane_changes", "LC", "{:.0f}"),
    ("lane_change_aborts", "LC aborts", "{:.0f}"),
    ("collisions", "coll", "{:.0f}"),
    ("min_gap_m", "min gap m", "{:.1f}"),
    ("min_ttc_s", "min TTC s", "{:.1f}"),
    ("rear_min_gap_m", "rear gap m", "{:.1f}"),
    ("gap_violation_s", "gap<2b s", "{:.1f}"),
    ("hard_brakes", "hard brakes", "{:.0f}"),
    ("solver_fallbacks", "solver fb", "{:.0f}"),
)
"""The summary keys of the table: (key, header, format)."""
GAP_TIME_TOL_S = 1e-9
"""s: gap times (gap_violation_s, sums of 0.1 s steps) that differ by rounding alone count as equal."""


def run_setting(conf, name: str, part: str, extra: list[str]) -> bool:
    """One setting's evaluation run of ``part`` (``traffic``: the sweep's flows, seeds and duration, in
    ``out_dir/<name>``; ``scenarios``: ``suite=scenarios`` on the sweep's ``scenario_seeds``, in
    ``out_dir/scenarios/<name>``); True when it wrote its results."""
    out = run_dir(conf, name, part)
    episodes = (
        [
            f"flows=[{','.join(conf.flows)}]",
            f"seeds=[{','.join(str(s) for s in conf.seeds)}]",
            f"duration={conf.duration}",
        ]
        if part == "traffic"
        else ["suite=scenarios", f"seeds=[{','.join(str(s) for s in conf.scenario_seeds)}]"]
    )
    cmd = [
        sys.executable,
        str(ROOT / "controller" / "evaluate.py"),
        *episodes,
        f"policies=[{','.join(conf.policies)}]",
        f"out_dir={out}",
        "resume=true",
        *conf.settings[name],
        *extra,
    ]
    print(f"== {name} ({part}): {' '.join(conf.settings[name])}", flush=True)
    return subprocess.run(cmd, cwd=ROOT).returncode == 0 and (out / "results.json").is_file()


def sweep_dir(conf) -> Path:
    """``out_dir``, a relative one under the repository (where the runs start)."""
    base = Path(conf.out_dir)
    return base if base.is_absolute() else ROOT / base


def run_dir(conf, name: str, part: str) -> Path:
    return sweep_dir(conf) / name if part == "traffic" else sweep_dir(conf) / "scenarios" / name


def _fmt(v, spec: str) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else spec.format(v)


def _ci(stat: dict | None, ci_key: str) -> str:
    if not stat or not math.isfinite(stat.get("mean", math.nan)):
        return ""
    lo, hi = stat[ci_key]
    return f"{stat['mean']:+.3f} [{lo:+.2f}, {hi:+.2f}] (p {stat['p_wilcoxon']:.2g}, n {stat['n']})"


SPEED_TIE_MPS = 0.05
"""m/s: settings whose mean speeds differ by less than this count as equally fast (the fewer hard brakes
then wins): eight traffic episodes do not tell smaller differences apart."""


def choose(
    results: dict[str, dict], events: dict[str, dict] | None, min_rear_gap: float, policy: str
) -> str | None:
    """The rule of conf/sweep.yaml for one MPC ``policy`` (each policy at its own best): the highest
    ``policy`` mean speed in traffic among the settings where, in traffic and (``events``: the settings'
    ``suite=scenarios`` results) in the scenarios, ``policy`` has no collision and keeps its smallest
    rear gap at least ``min_rear_gap``; speeds within :data:`SPEED_TIE_MPS` of the best go to the fewer
    hard brakes in traffic, then to the setting listed first. A setting without its scenario run, or
    without ``policy``, is not chosen (None where none qualifies)."""
    parts = [results] if events is None else [results, events]
    ok = []
    for name, res in results.items():
        runs = [part.get(name) for part in parts]
        if any(r is None or r["summary"].get(policy) is None for r in runs):
            continue
        own = [r["summary"][policy] for r in runs]
        if all(s["collisions"] == 0 and s["rear_min_gap_m"] >= min_rear_gap for s in own):  # NaN: not
            ok.append((name, res["summary"][policy]))
    if not ok:
        return None
    fastest = max(s["mean_speed_mps"] for _, s in ok)
    near = [(n, s) for n, s in ok if s["mean_speed_mps"] >= fastest - SPEED_TIE_MPS]
    return min(near, key=lambda ns: ns[1]["hard_brakes"])[0]  # min keeps the first of equals


EVENT_COLUMNS = (
    ("collisions", "coll", "{:.0f}"),
    ("min_gap_m", "min gap m", "{:.1f}"),
    ("min_ttc_s", "min TTC s", "{:.1f}"),
    ("gap_violation_s", "gap<2b s", "{:.1f}"),
    ("hard_brakes", "hard brakes", "{:.0f}"),
    ("reaction_time_s", "reaction s", "{:+.1f}"),
)
"""The per-scenario keys of the scenario table."""


def scenario_rows(events: dict[str, dict]) -> list[str]:
    """The scenario table: per setting, scenario and policy (each run's ``results.json`` "scenarios")."""
    rows = [
        "| setting | scenario | policy | " + " | ".join(h for _, h, _ in EVENT_COLUMNS) + " |",
        "|" + "---|" * (len(EVENT_COLUMNS) + 3),
    ]
    for name, res in events.items():
        for scenario, sec in res.get("scenarios", {}).items():
            for policy, s in sec["summary"].items():
                cells = [_fmt(s.get(k), spec) for k, _, spec in EVENT_COLUMNS]
                rows.append(f"| {name} | {scenario} | {policy} | " + " | ".join(cells) + " |")
    return rows


def rule_rows(results: dict[str, dict], events: dict[str, dict] | None) -> list[str]:
    """The rule's table: per setting the cslstm's speed and, in traffic and the scenarios, the keys the
    rule reads (collisions, time below 2b, the cslstm's smallest rear gap) with the hard brakes, each as
    cslstm / frozen_time."""

    def pair(r: dict | None, key: str, spec: str) -> str:
        if r is None:
            return "-"
        return f"{_fmt(r['summary']['cslstm'].get(key), spec)} / {_fmt(r['summary']['frozen_time'].get(key), spec)}"

    rows = [
        "| setting | cslstm speed m/s | frozen_time speed m/s | coll (traffic) | coll (scenarios) | gap<2b s "
        "(traffic) | gap<2b s (scenarios) | cslstm rear gap m (traffic / scenarios) | hard brakes (traffic) "
        "| hard brakes (scenarios) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, res in results.items():
        ev = (events or {}).get(name)
        s = res["summary"]
        rear = _fmt(s["cslstm"].get("rear_min_gap_m"), "{:.1f}")
        rear += " / " + (_fmt(ev["summary"]["cslstm"].get("rear_min_gap_m"), "{:.1f}") if ev else "-")
        rows.append(
            f"| {name} | {s['cslstm']['mean_speed_mps']:.2f} | {s['frozen_time']['mean_speed_mps']:.2f} | "
            f"{pair(res, 'collisions', '{:.0f}')} | {pair(ev, 'collisions', '{:.0f}')} | "
            f"{pair(res, 'gap_violation_s', '{:.1f}')} | {pair(ev, 'gap_violation_s', '{:.1f}')} | {rear} | "
            f"{pair(res, 'hard_brakes', '{:.0f}')} | {pair(ev, 'hard_brakes', '{:.0f}')} |"
        )
    return rows


def sweep_report(
    conf, results: dict[str, dict], missing: list[str], events: dict[str, dict] | None = None
) -> tuple[dict, str]:
    """``(sweep.json contents, sweep.md text)`` of the finished settings (``events``: their scenario runs)."""
    params = report_params(("mean_speed_mps",))
    own_pair = replace(params, pairs=(("cslstm", "frozen_time"),))
    ref = results.get(conf.reference)
    rows, out = [], {"settings": {}, "missing": missing, "reference": conf.reference}
    head = (
        "| setting | policy | " + " | ".join(h for _, h, _ in COLUMNS) + " | cslstm - frozen_time speed m/s"
    )
    head += f" | - same policy under {conf.reference}, speed m/s |"
    rows += [head, "|" + "---|" * (len(COLUMNS) + 4)]
    for name, res in results.items():
        pairs = paired_section(res["episodes"], list(res["summary"]), own_pair)
        vs_ref = (
            compare_runs(res, ref, params, list(res["summary"]))
            if ref is not None and name != conf.reference
            else {}
        )
        out["settings"][name] = {
            "overrides": list(conf.settings[name]),
            "summary": res["summary"],
            "paired": pairs,
            f"vs_{conf.reference}": vs_ref,
            "episodes": len(res["episodes"]),
        }
        for i, (policy, s) in enumerate(res["summary"].items()):
            cells = [_fmt(s.get(k), spec) for k, _, spec in COLUMNS]
            own = (
                _ci(pairs.get("cslstm-frozen_time", {}).get("mean_speed_mps"), params.ci_key)
                if i == 0
                else ""
            )
            against = _ci(vs_ref.get(f"{policy}: A-B", {}).get("mean_speed_mps"), params.ci_key)
            rows.append(
                f"| {name if i == 0 else ''} | {policy} | " + " | ".join(cells) + f" | {own} | {against} |"
            )
    if events is not None:
        for name, res in events.items():
            out["settings"].setdefault(name, {"overrides": list(conf.settings[name])})
            out["settings"][name]["scenarios"] = res.get("scenarios", {})
            out["settings"][name]["scenarios_summary"] = res["summary"]
        rows += ["", "scenarios (suite=scenarios):", "", *scenario_rows(events)]
    rows += ["", "what the rule reads (cslstm / frozen_time):", "", *rule_rows(results, events)]
    ds_min = float(OmegaConf.load(ROOT / "conf" / "controller" / "decision.yaml").ds_min)  # 2b
    chosen = {p: choose(results, events, ds_min, p) for p in conf.policies}
    out["chosen"] = chosen
    text = "\n".join(rows) + "\n\nchosen by the rule (conf/sweep.yaml), each policy at its own best:\n"
    text += "".join(f"- {p}: {c}\n" for p, c in chosen.items())
    best = best_overrides(conf, chosen)
    out["best_overrides"] = best
    if best:
        text += f"the evaluation at these settings: python controller/evaluate.py {' '.join(best)}\n"
    if missing:
        text += f"missing (not run yet, or their runs failed): {', '.join(missing)}\n"
    return out, text


def best_overrides(conf, chosen: dict[str, str | None]) -> list[str]:
    """The chosen settings as ``controller/evaluate.py`` overrides, each policy's own
    (``+policy_settings.<policy>.<group>.<key>=<value>``, from its setting's ``group.key=value``
    overrides); a policy without a chosen setting, or a setting that names a whole preset (``prediction=
    paper``), gives none."""
    out = []
    for policy, name in chosen.items():
        if name is None:
            continue
        for o in conf.settings[name]:
            key, _, value = str(o).partition("=")
            if "." in key:
                out.append(f"+policy_settings.{policy}.{key}={value}")
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(
        prog="python -m controller.experiment.sweep", description=__doc__.split("\n\n")[1]
    )
    ap.add_argument(
        "--only",
        default=None,
        help="comma-separated settings to run, e.g. paper,modes_rmse_k1 (the report covers every finished one)",
    )
    ap.add_argument("--report-only", action="store_true", help="run nothing, report the finished settings")
    ap.add_argument(
        "overrides", nargs="*", help="evaluate.py overrides for every run, e.g. control.scheme=rti"
    )
    args = ap.parse_args(argv)
    conf = OmegaConf.load(ROOT / "conf" / "sweep.yaml")
    only = [n for n in args.only.split(",") if n] if args.only else list(conf.settings)
    unknown = [n for n in only if n not in conf.settings]
    if unknown:
        sys.exit(f"error: unknown setting(s) {unknown}: choose from {list(conf.settings)} (conf/sweep.yaml)")
    if conf.reference not in conf.settings:
        sys.exit(f"error: reference '{conf.reference}' is none of the settings in conf/sweep.yaml: name one")
    parts = ["traffic", "scenarios"] if conf.scenarios else ["traffic"]
    failed = []
    if not args.report_only:
        for name in only:
            for part in parts:
                if not run_setting(conf, name, part, args.overrides):
                    failed.append(f"{name} ({part})")
    found: dict[str, dict[str, dict]] = {part: {} for part in parts}
    missing = []
    for name in conf.settings:
        for part in parts:
            label, p = f"{name} ({part})", run_dir(conf, name, part) / "results.json"
            res = json.loads(p.read_text()) if p.is_file() and label not in failed else None
            if res is not None and all(s is not None for s in res["summary"].values()):
                found[part][name] = res
            else:  # not run, its run failed (an earlier run's results are not its), or a policy ran no episode
                missing.append(label)
    results = found["traffic"]
    if not results:
        sys.exit(f"error: no setting has finished under {conf.out_dir}: run the sweep first")
    data, text = sweep_report(conf, results, missing, found.get("scenarios"))
    atomic_write_text(sweep_dir(conf) / "sweep.json", json.dumps(data, indent=2) + "\n")
    atomic_write_text(sweep_dir(conf) / "sweep.md", text)
    print(text)
    if failed:
        sys.exit(
            f"error: the run of {', '.join(failed)} failed (see its output above); the others are reported"
        )


if __name__ == "__main__":
    main()
