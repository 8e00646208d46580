"""Paired statistics of two policies on identical traffic (docs/evaluation.md, Paired statistics;
``results.json`` "paired").

Every policy of an episode runs on the same flow and seed, so the comparison is paired: for each summary
metric, the per-episode differences ``A - B`` (e.g. ``cslstm - frozen_time``), their mean, a bootstrap
confidence interval of the mean (``scipy.stats.bootstrap`` resampling the per-episode differences, with a
fixed ``random_state`` so that the interval is reproducible) and the Wilcoxon signed-rank test's p-value
(``scipy.stats.wilcoxon``, zero differences dropped).

Conventions: ``n`` counts the episodes where both policies finished and both values are finite (a
minimum TTC is inf when nothing ever closed in; such episodes are left out of that metric). All
differences zero: mean 0, interval [0, 0] and p = 1.0 (nothing to tell apart). All differences equal but
not zero: the interval is that value (the bootstrap distribution is a point) and p is the test's. Fewer
than two episodes: interval and p NaN. Where the BCa interval is undefined (e.g. one episode differs and
the others are tied), the percentile interval is reported instead.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace

import numpy as np
from scipy import stats

from controller.loop.trace import SAFETY_KEYS

PAIRED_SKIP = ("travel_s", "duration_s")
"""Per-episode bookkeeping that is no metric (the same for every policy by construction)."""


@dataclass(frozen=True)
class PairedParams:
    """conf/evaluate.yaml ``report``."""

    pairs: tuple  # (A, B) policy pairs: differences A - B per episode
    metrics: tuple | None  # the summary metrics to pair; None: every metric the episodes report
    confidence_level: float  # of the bootstrap interval (0.95: "ci95")
    n_resamples: int  # bootstrap resamples
    random_state: int  # seed of the bootstrap's resampling (the same interval on every run)
    method: str  # scipy.stats.bootstrap's interval method ("BCa", "percentile", "basic")

    def __post_init__(self) -> None:
        object.__setattr__(self, "pairs", tuple(tuple(p) for p in self.pairs))
        if self.metrics is not None:
            object.__setattr__(self, "metrics", tuple(self.metrics))

    @property
    def ci_key(self) -> str:
        return f"ci{self.confidence_level * 100:g}"


def pair_name(a: str, b: str) -> str:
    return f"{a}-{b}"


def episode_metrics(record: dict) -> list[str]:
    """The numeric per-episode metrics of one policy's episode record, in its order."""
    return [
        k
        for k, v in record.items()
        if k not in PAIRED_SKIP and "_samples_" not in k and _is_number(v) and k not in ("failed",)
    ]


def _is_number(v) -> bool:
    if isinstance(v, bool):
        return False
    if isinstance(v, int | float):
        return True
    return isinstance(v, str) and v.lower() in ("inf", "-inf", "nan", "infinity", "-infinity")


def paired_differences(episodes: list[dict], a: str, b: str, metric: str) -> np.ndarray:
    """``A - B`` of ``metric`` per episode where both policies finished and both values are finite."""
    out = []
    for e in episodes:
        pa, pb = e["policies"].get(a), e["policies"].get(b)
        if not pa or not pb or pa.get("failed") or pb.get("failed") or metric not in pa or metric not in pb:
            continue
        va, vb = float(pa[metric]), float(pb[metric])
        if math.isfinite(va) and math.isfinite(vb):
            out.append(va - vb)
    return np.asarray(out, dtype=float)


def paired_statistic(d: np.ndarray, params: PairedParams) -> dict:
    """Mean, bootstrap interval of the mean, n and the Wilcoxon signed-rank p-value of differences ``d``."""
    n = len(d)
    res = {"mean": float(np.mean(d)) if n else math.nan, params.ci_key: [math.nan, math.nan], "n": n}
    res["p_wilcoxon"] = math.nan
    if n < 2:
        return res
    if np.all(d == 0):
        res[params.ci_key] = [0.0, 0.0]
        res["p_wilcoxon"] = 1.0
        return res
    res["p_wilcoxon"] = float(stats.wilcoxon(d).pvalue)
    if np.all(d == d[0]):
        res[params.ci_key] = [float(d[0]), float(d[0])]
        return res
    res[params.ci_key] = _bootstrap(d, params, params.method)
    if not all(math.isfinite(x) for x in res[params.ci_key]) and params.method != "percentile":
        res[params.ci_key] = _bootstrap(d, params, "percentile")
    return res


def _bootstrap(d: np.ndarray, params: PairedParams, method: str) -> list[float]:
    with warnings.catch_warnings():  # an undefined BCa interval warns and returns NaN: handled above
        warnings.simplefilter("ignore")
        ci = stats.bootstrap(
            (d,),
            np.mean,
            n_resamples=params.n_resamples,
            confidence_level=params.confidence_level,
            method=method,
            random_state=params.random_state,
        ).confidence_interval
    return [float(ci.low), float(ci.high)]


def paired_section(episodes: list[dict], policies: list[str], params: PairedParams) -> dict:
    """``{"A-B": {metric: {"mean", "ci95", "n", "p_wilcoxon"}}}`` for the configured pairs whose two
    policies both ran; every metric both report (or ``params.metrics``), in the episodes' order."""
    out = {}
    for a, b in params.pairs:
        if a not in policies or b not in policies:
            continue
        metrics = params.metrics
        if metrics is None:
            seen: dict[str, None] = {}
            for e in episodes:
                ra, rb = e["policies"].get(a, {}), e["policies"].get(b, {})
                for k in episode_metrics(ra):
                    if k in rb:
                        seen.setdefault(k)
            metrics = tuple(seen)
        out[pair_name(a, b)] = {
            m: paired_statistic(paired_differences(episodes, a, b, m), params) for m in metrics
        }
    return out


def known_metrics(summary_keys: tuple, horizon_tags: list[str]) -> list[str]:
    """Every per-episode summary metric name (for the config check of ``report.metrics``)."""
    pred = [f"{p}prediction_rmse_{t}_m" for p in ("", "baseline_") for t in horizon_tags]
    return [*summary_keys, *SAFETY_KEYS, *pred]


def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return "nan"
    a = abs(v)
    digits = 3 if a < 1 else 2 if a < 100 else 0
    return f"{v:+.{digits}f}"


def paired_table(paired: dict, ci_key: str = "ci95") -> str:
    """Markdown: one row per metric, one column per pair, ``mean [lo, hi] (p, n)``."""
    if not paired:
        return ""
    pairs = list(paired)
    metrics: dict[str, None] = {}
    for p in pairs:
        for m in paired[p]:
            metrics.setdefault(m)
    head = "| metric | " + " | ".join(p.replace("-", " - ") for p in pairs) + " |"
    lines = [head, "|---|" + "---|" * len(pairs)]
    for m in metrics:
        cells = []
        for p in pairs:
            s = paired[p].get(m)
            if s is None or not s["n"]:
                cells.append("-")
                continue
            lo, hi = s[ci_key]
            pv = s["p_wilcoxon"]
            p_txt = f"p {pv:.2g}" if math.isfinite(pv) else "p -"
            cells.append(f"{_fmt(s['mean'])} [{_fmt(lo)}, {_fmt(hi)}] ({p_txt}, n {s['n']})")
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def compare_runs(run_a: dict, run_b: dict, params: PairedParams, policies: list[str] | None = None) -> dict:
    """Two runs' ``results.json`` contents on the same episodes (e.g. the NMPC's two schemes): per policy
    both ran, ``{"<policy>: A-B": {metric: statistic}}`` over the episodes (flow, seed, scenario) both
    finished. Each run's traffic is identical by construction, so the comparison is paired as within one
    run."""

    def key(e: dict) -> tuple:
        return (e.get("scenario"), e["flow"], int(e["seed"]))

    b_by_key = {key(e): e for e in run_b["episodes"]}
    both = [(e, b_by_key[key(e)]) for e in run_a["episodes"] if key(e) in b_by_key]
    names = policies or [p for p in run_a["summary"] if p in run_b["summary"]]
    merged = [
        {
            "policies": {
                **{f"{p}@A": ea["policies"][p] for p in names if p in ea["policies"]},
                **{f"{p}@B": eb["policies"][p] for p in names if p in eb["policies"]},
            }
        }
        for ea, eb in both
    ]
    pairs = tuple((f"{p}@A", f"{p}@B") for p in names)
    section = paired_section(merged, [x for pair in pairs for x in pair], replace(params, pairs=pairs))
    named = zip(names, pairs, strict=True)
    return {f"{p}: A-B": section[pair_name(a, b)] for p, (a, b) in named if pair_name(a, b) in section}


def report_params(metrics: tuple | None = None) -> PairedParams:
    """The statistics settings of conf/evaluate.yaml's ``report`` (instantiated as the evaluation does,
    ``config.paired_params``), with no pairs and ``metrics``."""
    from pathlib import Path

    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    conf = OmegaConf.load(Path(__file__).resolve().parents[2] / "conf" / "evaluate.yaml").report
    return replace(instantiate(conf, _convert_="all"), pairs=(), metrics=metrics)


def main(argv: list[str] | None = None) -> None:
    """``python -m controller.experiment.paired RUN_A RUN_B``: paired differences A - B per policy between
    two evaluation runs (their out_dirs or results.json files) on the same flows and seeds, with the
    statistics settings of conf/evaluate.yaml's ``report``."""
    import argparse
    import json
    import sys
    from pathlib import Path

    ap = argparse.ArgumentParser(prog="python -m controller.experiment.paired", description=main.__doc__)
    ap.add_argument("run_a", help="out_dir (or results.json) of run A")
    ap.add_argument("run_b", help="out_dir (or results.json) of run B")
    ap.add_argument("--policies", nargs="*", default=None, help="the policies to compare (default: both ran)")
    ap.add_argument("--metrics", nargs="*", default=None, help="the metrics (default: every one)")
    ap.add_argument("--json", default=None, help="also write the statistics to this file")
    args = ap.parse_args(argv)
    runs = []
    for r in (args.run_a, args.run_b):
        p = Path(r) / "results.json" if Path(r).is_dir() else Path(r)
        try:
            runs.append(json.loads(p.read_text()))
        except (OSError, ValueError) as exc:
            sys.exit(f"error: cannot read results '{p}' ({exc}): give an evaluation's out_dir or results.json")
    params = report_params(tuple(args.metrics) if args.metrics else None)
    out = compare_runs(runs[0], runs[1], params, args.policies)
    if not out:
        sys.exit("error: the two runs share no policy and episode: compare runs of the same flows and seeds")
    print(f"paired differences A - B per episode, A = {args.run_a}, B = {args.run_b}: mean [{params.ci_key} "
          "bootstrap] (Wilcoxon signed-rank p, episodes)\n")
    print(paired_table(out, params.ci_key))
    if args.json:
        from datagen.files import atomic_write_text

        atomic_write_text(Path(args.json), json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
