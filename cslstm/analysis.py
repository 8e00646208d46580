"""python cslstm/analysis.py [checkpoint=checkpoints/cslstm.pt] [data.root=data/sumo] [out_dir=results/cslstm]

Where the prediction error on the test split comes from (docs/training.md): the share of the samples that are
calm (their longitudinal acceleration, from second differences of the 10 Hz positions, stays below
``calm_accel_mps2`` throughout their last ``calm_window_s``), the share of frozen
time's squared error at the horizon those samples carry (and the RMSE it amounts to), and the median
1 s error of frozen time and of the CS-LSTM (the most likely mode's mean, as the MPC uses it), over all
samples and over the calm ones. Prints the figures and writes ``out_dir/analysis.json``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig

from cslstm import export as ex
from cslstm.baselines import frozen_time
from cslstm.export import CheckpointError
from cslstm.metrics import horizon_steps
from datagen.dataset import DatasetError


def calm(history: np.ndarray, frame_rate_hz: float, window_frames: int, accel_tol: float) -> np.ndarray:
    """Samples whose longitudinal acceleration stays below ``accel_tol`` (length units / s^2) over the last
    ``window_frames`` of ``history (B, T, 2)`` (10 Hz positions, last = now; column 1 longitudinal)."""
    lon = history[:, -(window_frames + 2) :, 1]
    accel = np.diff(lon, n=2, axis=1) * frame_rate_hz**2
    return np.all(np.abs(accel) < accel_tol, axis=1)


@torch.no_grad()
def most_likely_errors(model, ds, ids: np.ndarray, step: int, batch_size: int) -> np.ndarray:
    """Distance (length units) between the most likely mode's mean and the truth at future sample ``step``
    (down-sampled index), per sample of ``ids``; NaN where the future is cut."""
    out = np.full(len(ids), np.nan)
    for lo in range(0, len(ids), batch_size):
        b = ds[ids[lo : lo + batch_size]]
        modes, lat_p, lon_p = model.predict_modes(b["hist"], b["nbrs"], b["nbr_batch"], b["nbr_cell"])
        m = lon_p.argmax(1) * lat_p.shape[1] + lat_p.argmax(1)
        mean = modes[m, step, torch.arange(len(m)), 0:2]  # (B, 2)
        err = torch.linalg.norm(mean - b["fut"][step], dim=-1).double().numpy()
        out[lo : lo + len(err)] = np.where(b["fut_mask"][step].numpy() > 0, err, np.nan)
    return out


def run(cfg: DictConfig) -> dict:
    from cslstm.data import data_roots, export_samples, length_to_m  # imports lightning

    model, side = ex.load(str(cfg.checkpoint))
    units = str(cfg.data.units)
    to_m = length_to_m(units)
    rate = float(cfg.data.frame_rate_hz)
    ex.check_against(side, cfg.checkpoint, grid=cfg.data.grid, frame_rate_hz=rate, units=units)
    roots = data_roots(cfg.data)
    ds, win = export_samples(cfg.data, side, str(cfg.split))  # the layout the sidecar names
    ids = np.arange(len(ds))
    hist, fut, mask = ds.full_rate(ids, win.t_h, win.t_f)
    ft = frozen_time(hist, win.t_f, int(cfg.frozen_time.velocity_frames))
    h_frames = int(round(float(cfg.horizon_s) * rate))
    one_frames = int(round(float(cfg.short_horizon_s) * rate))
    if not 0 < one_frames <= h_frames <= win.t_f:
        raise ValueError(
            f"need 0 < short_horizon_s <= horizon_s <= the checkpoint's t_f = {win.t_f / rate:g} s, "
            f"got {cfg.short_horizon_s}, {cfg.horizon_s}"
        )
    is_calm = calm(hist, rate, int(round(float(cfg.calm_window_s) * rate)), float(cfg.calm_accel_mps2) / to_m)
    full = mask[:, h_frames - 1]  # samples with a future at the horizon
    se = np.sum((ft[:, h_frames - 1] - fut[:, h_frames - 1]) ** 2, axis=-1) * to_m**2
    se_all, se_calm = float(se[full].sum()), float(se[full & is_calm].sum())
    n_full = int(full.sum())
    ft_1s = np.linalg.norm(ft[:, one_frames - 1] - fut[:, one_frames - 1], axis=-1) * to_m
    ft_1s = np.where(mask[:, one_frames - 1], ft_1s, np.nan)
    step = horizon_steps([float(cfg.short_horizon_s)], rate, win.d_s, win.t_f // win.d_s)[0]
    cs_1s = most_likely_errors(model, ds, ids, step, int(cfg.data.eval_batch_size)) * to_m
    res = {
        "checkpoint": str(cfg.checkpoint),
        "dataset": {"root": roots[0] if len(roots) == 1 else roots, "split": str(cfg.split)},
        "calm_definition": {
            "accel_below_mps2": float(cfg.calm_accel_mps2),
            "window_s": float(cfg.calm_window_s),
        },
        "horizon_s": float(cfg.horizon_s),
        "samples_with_horizon": n_full,
        "calm_share": float((full & is_calm).sum() / max(n_full, 1)),
        "calm_share_of_frozen_time_squared_error": se_calm / se_all if se_all > 0 else float("nan"),
        "frozen_time_rmse_m": float(np.sqrt(se_all / max(n_full, 1))),
        "calm_rmse_share_m": float(np.sqrt(se_calm / max(n_full, 1))),
        "short_horizon_s": float(cfg.short_horizon_s),
        "median_error_m": {
            "frozen_time": float(np.nanmedian(ft_1s)),
            "cslstm": float(np.nanmedian(cs_1s)),
            "frozen_time_calm": float(np.nanmedian(ft_1s[is_calm])),
            "cslstm_calm": float(np.nanmedian(cs_1s[is_calm])),
        },
    }
    out = Path(str(cfg.out_dir))
    out.mkdir(parents=True, exist_ok=True)
    (out / "analysis.json").write_text(json.dumps(res, indent=2) + "\n")
    med = res["median_error_m"]
    h, s = res["horizon_s"], res["short_horizon_s"]
    print(
        f"{n_full} test samples with a {h:g} s future; {res['calm_share']:.1%} of them are calm (|a| < "
        f"{cfg.calm_accel_mps2:g} m/s^2 throughout their last {cfg.calm_window_s:g} s) and carry "
        f"{res['calm_share_of_frozen_time_squared_error']:.1%} of frozen time's squared error at {h:g} s "
        f"(an RMSE share of {res['calm_rmse_share_m']:.2f} m of {res['frozen_time_rmse_m']:.2f} m)"
    )
    print(
        f"median {s:g} s error: frozen time {med['frozen_time'] * 1e3:.1f} mm, CS-LSTM {med['cslstm'] * 1e3:.1f} mm "
        f"(calm samples: {med['frozen_time_calm'] * 1e3:.1f} mm, {med['cslstm_calm'] * 1e3:.1f} mm)"
    )
    print(f"wrote {out / 'analysis.json'}")
    return res


@hydra.main(config_path="../conf", config_name="cslstm_analysis", version_base=None)
def main(cfg: DictConfig) -> None:
    try:
        run(cfg)
    except (DatasetError, CheckpointError) as exc:
        sys.exit(f"error: {exc}")
    except ValueError as exc:
        sys.exit(f"error: {str(exc).splitlines()[0]}")


if __name__ == "__main__":
    main()
