"""The prediction settings sweep (README, Predicted lanes; conf/sweep.yaml).

``python -m controller.experiment.sweep [--only NAME ...] [OVERRIDE ...]`` runs ``controller/evaluate.py``
once per setting of conf/sweep.yaml on the same flows, seeds and duration (``out_dir/<setting>``, resumed
where a run stopped; OVERRIDEs go to every run, e.g. ``control.scheme=rti``), then writes
``out_dir/sweep.json`` and ``out_dir/sweep.md``: per setting and policy the closed-loop summary, the
paired ``cslstm - frozen_time`` mean speed, each policy paired against the same policy under the
reference setting, and the setting the rule in conf/sweep.yaml picks. A setting whose run failed is
reported as missing; the others are kept.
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


def run_setting(conf, name: str, overrides: list[str], extra: list[str]) -> bool:
    """One setting's evaluation run; True when it wrote its results."""
    out = Path(conf.out_dir) / name
    cmd = [
        sys.executable,
        str(ROOT / "controller" / "evaluate.py"),
        f"flows=[{','.join(conf.flows)}]",
        f"seeds=[{','.join(str(s) for s in conf.seeds)}]",
        f"duration={conf.duration}",
        f"policies=[{','.join(conf.policies)}]",
        f"out_dir={out}",
        "resume=true",
        *overrides,
        *extra,
    ]
    print(f"== {name}: {' '.join(overrides)}", flush=True)
    return subprocess.run(cmd, cwd=ROOT).returncode == 0 and (out / "results.json").is_file()


def _fmt(v, spec: str) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else spec.format(v)


def _ci(stat: dict | None, ci_key: str) -> str:
    if not stat or not math.isfinite(stat.get("mean", math.nan)):
        return ""
    lo, hi = stat[ci_key]
    return f"{stat['mean']:+.3f} [{lo:+.2f}, {hi:+.2f}] (p {stat['p_wilcoxon']:.2g}, n {stat['n']})"


def choose(results: dict[str, dict], reference: str) -> str | None:
    """The rule of conf/sweep.yaml: the best cslstm mean speed where no MPC policy collides and the
    cslstm's gap_violation_s and hard_brakes are no more than under the reference setting."""
    ref = results.get(reference, {}).get("summary", {}).get("cslstm")
    best, best_speed = None, -math.inf
    for name, res in results.items():
        s = res["summary"]
        if any(s[p]["collisions"] > 0 for p in s) or "cslstm" not in s:
            continue
        c = s["cslstm"]
        if ref is not None and (
            c["gap_violation_s"] > ref["gap_violation_s"] + 1e-9 or c["hard_brakes"] > ref["hard_brakes"]
        ):
            continue
        if c["mean_speed_mps"] > best_speed:
            best, best_speed = name, c["mean_speed_mps"]
    return best


def sweep_report(conf, results: dict[str, dict], missing: list[str]) -> tuple[dict, str]:
    """``(sweep.json contents, sweep.md text)`` of the finished settings."""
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
    chosen = choose(results, conf.reference)
    out["chosen"] = chosen
    text = "\n".join(rows) + f"\n\nchosen by the rule (conf/sweep.yaml): {chosen}\n"
    if missing:
        text += f"missing (their runs failed): {', '.join(missing)}\n"
    return out, text


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(
        prog="python -m controller.experiment.sweep", description=__doc__.split("\n\n")[1]
    )
    ap.add_argument(
        "--only",
        nargs="*",
        default=None,
        help="run only these settings (the report covers every finished one)",
    )
    ap.add_argument("--report-only", action="store_true", help="run nothing, report the finished settings")
    ap.add_argument(
        "overrides", nargs="*", help="evaluate.py overrides for every run, e.g. control.scheme=rti"
    )
    args = ap.parse_args(argv)
    conf = OmegaConf.load(ROOT / "conf" / "sweep.yaml")
    unknown = [n for n in args.only or [] if n not in conf.settings]
    if unknown or conf.reference not in conf.settings:
        sys.exit(
            f"error: unknown setting(s) {unknown or [conf.reference]}: "
            f"choose from {list(conf.settings)} (conf/sweep.yaml)"
        )
    failed = []
    if not args.report_only:
        for name in args.only or list(conf.settings):
            if not run_setting(conf, name, list(conf.settings[name]), args.overrides):
                failed.append(name)
    results, missing = {}, []
    for name in conf.settings:
        p = Path(conf.out_dir) / name / "results.json"
        if p.is_file():
            results[name] = json.loads(p.read_text())
        else:
            missing.append(name)
    if not results:
        sys.exit(f"error: no setting has finished under {conf.out_dir}: run the sweep first")
    data, text = sweep_report(conf, results, missing)
    atomic_write_text(Path(conf.out_dir) / "sweep.json", json.dumps(data, indent=2) + "\n")
    atomic_write_text(Path(conf.out_dir) / "sweep.md", text)
    print(text)
    if failed:
        sys.exit(
            f"error: the run of {', '.join(failed)} failed (see its output above); the others are reported"
        )


if __name__ == "__main__":
    main()
