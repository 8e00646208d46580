"""python cslstm/evaluate.py [checkpoint=checkpoints/cslstm.pt] [data=ngsim data.root=DIR] [out_dir=results/cslstm]

Test-split RMSE (m) at 1..5 s and NLL of an exported CS-LSTM (the most likely maneuver's mean, as the
paper feeds the MPC, and the probability-weighted mean of the six modes) against frozen time
(:func:`cslstm.baselines.frozen_time`, the function the closed loop's frozen-time predictor calls), also
longitudinal and lateral apart, the share of the error from slow-downs nothing in the history
announces (:func:`cslstm.metrics.unannounced_braking`), and how early each predictor announces the lane
changes at matched false-alarm rates (:func:`cslstm.metrics.anticipation_report`, ``anticipation.png``), and
how often the real vehicle passes each predictor's equal-risk margins stored in the sidecar
(:func:`cslstm.margins.risk_report`: at ``risk``, the closed loop's ``prediction.risk``, per tail and
horizon, and at every stored risk, ``reliability.png``; null where the sidecar has none). Writes
``out_dir/metrics.json``, prints the table and draws the paper's Fig. 3 style plot
(``out_dir/fig3_longitudinal.png``: longitudinal position over the horizon, truth / frozen time / CS-LSTM),
each file atomically (:func:`datagen.files.atomic_write`); an ``out_dir`` that cannot be written is
refused before the model is loaded.
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig

from cslstm import export as ex
from cslstm import margins, metrics
from cslstm.baselines import frozen_time
from cslstm.export import CheckpointError
from datagen.dataset import DatasetError
from datagen.files import OutputError, atomic_write, atomic_write_text, output_dir_problem

log = logging.getLogger("cslstm.evaluate")


def run(cfg: DictConfig) -> dict:
    from cslstm.data import check_metas, export_samples, length_to_m  # lightning

    problem = output_dir_problem(str(cfg.out_dir), "out_dir")
    if problem is not None:
        raise OutputError(problem)
    model, side = ex.load(str(cfg.checkpoint))
    units = str(cfg.data.units)
    to_m = length_to_m(units)
    ex.check_against(
        side, cfg.checkpoint, grid=cfg.data.grid, frame_rate_hz=float(cfg.data.frame_rate_hz), units=units
    )
    meta = check_metas(cfg.data)
    digest = (meta or {}).get("digest")
    if digest and side.get("dataset", {}).get("digest") not in (None, digest):
        log.info(
            "note: %s was trained on dataset %s..., evaluating on %s...",
            cfg.checkpoint,
            str(side["dataset"]["digest"])[:12],
            digest[:12],
        )
    ds, win = export_samples(cfg.data, side, str(cfg.split))
    rate = float(side["frame_rate_hz"])
    vf = int(cfg.frozen_time.velocity_frames)
    # the sample geometry and batching both scorings share
    common = dict(
        horizons_s=tuple(cfg.horizons_s),
        frame_rate_hz=rate,
        t_h=win.t_h,
        t_f=win.t_f,
        d_s=win.d_s,
        velocity_frames=vf,
        batch_size=int(cfg.data.eval_batch_size),
    )
    res = metrics.evaluate_split(model, ds, length_to_m=to_m, **common)
    u = cfg.unannounced
    res["unannounced_braking"] = metrics.unannounced_braking(
        model,
        ds,
        quiet_accel=float(u.quiet_accel) / to_m,
        brake_accel=float(u.brake_accel) / to_m,
        **common,
    )
    a = cfg.anticipation
    res["anticipation"] = metrics.anticipation_report(
        model,
        ds,
        frame_rate_hz=rate,
        t_h=win.t_h,
        t_f=win.t_f,
        d_s=win.d_s,
        velocity_frames=vf,
        footprint_s=float(a.footprint_s),
        lookback_s=float(a.lookback_s),
        onset=float(a.onset_m) / to_m,
        max_keep=int(a.max_keep),
        seed=int(a.seed),
        batch_size=int(cfg.data.eval_batch_size),
    )
    res.update(risk_section(cfg, model, side, ds, win, to_m))
    res["checkpoint"] = str(cfg.checkpoint)
    root = cfg.data.root
    res["dataset"] = {
        "root": str(root) if isinstance(root, str) else [str(r) for r in root],
        "split": str(cfg.split),
        "digest": digest,
    }
    out = Path(str(cfg.out_dir))
    atomic_write_text(out / "metrics.json", json.dumps(res, indent=2) + "\n")
    print(metrics.table(res))
    print(metrics.axis_table(res))
    print(metrics.unannounced_table(res["unannounced_braking"]))
    print(metrics.anticipation_table(res["anticipation"]))
    if res["exceedance"] is not None:
        print(margins.risk_table(res))
    else:
        print(f"no equal-risk margins in the sidecar (store them with {margins.CALIBRATE}): no exceedance")
    print(f"wrote {out / 'metrics.json'}")
    if cfg.plot and int(cfg.n_plot) > 0:
        fig = plot_cases(model, ds, win, rate, vf, int(cfg.n_plot), to_m, out / "fig3_longitudinal.png")
        print(f"wrote {fig}")
        print(f"wrote {plot_anticipation(res['anticipation'], out / 'anticipation.png')}")
        if res["reliability"] is not None:
            print(f"wrote {plot_reliability(res['reliability'], out / 'reliability.png')}")
    return res


def risk_section(cfg: DictConfig, model, side: dict, ds, win, to_m: float) -> dict:
    """metrics.json's ``risk``, ``exceedance``, ``coverage``, ``reliability`` (:func:`margins.risk_report`
    on the split's samples, binned as the sidecar's calibration was); None each without one."""
    cal = (side.get("calibration") or {}).get("risk")
    if not cal:
        return dict.fromkeys(("risk", "exceedance", "coverage", "reliability"))
    errors = margins.sample_errors(
        model,
        ds,
        frame_rate_hz=float(side["frame_rate_hz"]),
        t_h=win.t_h,
        t_f=win.t_f,
        d_s=win.d_s,
        length_to_m=to_m,
        velocity_frames=int(cal["observed"]["velocity_frames"]),
        accel_frames=int(cal["observed"]["accel_frames"]),
        batch_size=int(cfg.data.eval_batch_size),
    )
    return margins.risk_report(
        errors, cal, float(cfg.risk), tuple(cfg.horizons_s), float(side["frame_rate_hz"])
    )


def plot_reliability(rel: dict, path: Path) -> Path:
    """Observed against nominal exceedance per predictor and tail: the mean over the horizons, the bar
    their range."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    levels = np.asarray(rel["levels"])
    fig, ax = plt.subplots(figsize=(6.0, 4.6))
    ax.plot(levels, levels, color="k", lw=0.8, label="nominal")
    colors = {"cslstm": "tab:blue", "frozen_time": "tab:orange"}
    markers = {"lat": "o", "lon_leader": "v", "lon_follower": "^"}
    for p, color in colors.items():
        for j, (tail, marker) in enumerate(markers.items()):
            v = np.asarray(rel[p][tail])  # (levels, horizons)
            x = levels * (1.0 + 0.04 * (j - 1))  # side by side
            mid = v.mean(1)
            ax.errorbar(
                x,
                mid,
                yerr=[mid - v.min(1), v.max(1) - mid],
                fmt=marker,
                color=color,
                ms=4,
                capsize=2,
                label=f"{p} {tail}",
            )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("nominal risk (calibrated on the validation split)")
    ax.set_ylabel("observed one-sided exceedance (test split)")
    hs = rel["horizons_s"]
    ax.set_title(f"Equal-risk margins: mean over {hs[0]:g}-{hs[-1]:g} s (bars: the range)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format=path.suffix.lstrip(".")))
    plt.close(fig)
    return path


def plot_anticipation(antic: dict, path: Path) -> Path:
    """Median anticipation (s before the crossing) against the false-alarm rate its threshold achieves, per
    trigger."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 4.2))
    labels = {
        "cslstm": "CS-LSTM maneuver probability",
        "cslstm_footprint": "CS-LSTM path footprint",
        "frozen_time": "frozen time path footprint",
    }
    for key, label in labels.items():
        c = antic[key]["curve"]
        # the rate each threshold achieves (a score that never alarms on lane keeping stays at 0)
        ax.plot(c["achieved_false_alarm_rate"], c["median_s"], marker=".", label=label)
    ax.set_xscale("symlog", linthresh=1e-3)
    ax.set_xlabel("false-alarm rate achieved (lane-keeping samples)")
    ax.set_ylabel("median anticipation before the crossing (s)")
    ax.set_title(f"Lane-change anticipation ({antic['n_lane_changes']} lane changes)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format=path.suffix.lstrip(".")))
    plt.close(fig)
    return path


def plot_cases(model, ds, win, rate: float, velocity_frames: int, n: int, to_m: float, path: Path) -> Path:
    """Fig. 3 of the paper for ``n`` test cases with a full future, picked at quantiles of frozen time's
    error at the horizon: longitudinal position (truth, frozen time, CS-LSTM) and the error of each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    full = np.flatnonzero(ds.index.last_col - ds.index.col >= win.t_f)
    if len(full) == 0:
        full = np.arange(len(ds))
    hist, fut, _ = ds.full_rate(full, win.t_h, win.t_f)
    ft = frozen_time(hist, win.t_f, velocity_frames)
    err = np.linalg.norm(ft[:, -1] - fut[:, -1], axis=1)
    order = np.argsort(err)
    qs = [0.5, 0.8, 0.95, 0.99, 0.9, 0.7, 0.6, 0.3][:n]
    pick = full[order[np.minimum((np.array(qs) * (len(order) - 1)).astype(int), len(order) - 1)]]
    batch = ds[pick]
    with torch.no_grad():
        pred, _, _ = model(batch["hist"], batch["nbrs"], batch["nbr_batch"], batch["nbr_cell"])
    hist, fut, _ = ds.full_rate(pick, win.t_h, win.t_f)
    ft = frozen_time(hist, win.t_f, velocity_frames)
    mu = pred[:, :, 1].numpy().T  # (k, T_f') longitudinal, relative
    t_hist = np.arange(-win.t_h, 1) / rate
    t_fut = np.arange(1, win.t_f + 1) / rate
    t_pred = np.arange(win.d_s, win.t_f + 1, win.d_s) / rate
    fig, axes = plt.subplots(2, len(pick), figsize=(4.2 * len(pick), 6.4), squeeze=False, sharex=True)
    for i in range(len(pick)):
        y0 = hist[i, -1, 1]
        ax = axes[0, i]
        ax.plot(t_hist, hist[i, :, 1] * to_m, color="0.5", label="history")
        ax.plot(t_fut, fut[i, :, 1] * to_m, "k", label="truth")
        ax.plot(t_fut, ft[i, :, 1] * to_m, "--", color="tab:orange", label="frozen time")
        ax.plot(t_pred, (y0 + mu[i]) * to_m, color="tab:blue", label="CS-LSTM")
        ax.set_title(
            f"case {int(pick[i])}: frozen time {err[order][int(qs[i] * (len(order) - 1))] * to_m:.2f} m "
            f"at {win.t_f / rate:g} s"
        )
        ax.grid(alpha=0.3)
        if i == 0:
            ax.set_ylabel("longitudinal position (m)")
            ax.legend(loc="upper left", fontsize=8)
        ax = axes[1, i]
        ax.axhline(0.0, color="k", lw=0.8)
        ax.plot(t_fut, (ft[i, :, 1] - fut[i, :, 1]) * to_m, "--", color="tab:orange", label="frozen time")
        truth_at = fut[i, win.d_s - 1 :: win.d_s, 1]
        ax.plot(t_pred, (y0 + mu[i] - truth_at) * to_m, color="tab:blue", label="CS-LSTM")
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
        if i == 0:
            ax.set_ylabel("longitudinal error (m)")
            ax.legend(loc="lower left", fontsize=8)
    fig.suptitle("Longitudinal position prediction (cf. paper Fig. 3)")
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format=path.suffix.lstrip(".")))
    plt.close(fig)
    return path


@hydra.main(config_path="../conf", config_name="cslstm_evaluate", version_base=None)
def main(cfg: DictConfig) -> None:
    try:
        run(cfg)
    except (DatasetError, CheckpointError, OutputError) as exc:
        sys.exit(f"error: {exc}")
    except ValueError as exc:
        sys.exit(f"error: {str(exc).splitlines()[0]}")


if __name__ == "__main__":
    main()
