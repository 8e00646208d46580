"""python cslstm/calibrate.py [checkpoint=checkpoints/cslstm.pt] [data.root=data/sumo]

The closed loop's margins (``prediction.margin=rmse``, docs/prediction.md): the validation RMSE per
horizon step, longitudinal and lateral, of the CS-LSTM's most likely maneuver *and* of frozen time
(:func:`cslstm.baselines.frozen_time`, the closed loop's constant-velocity predictor) on the very same
samples of the validation split, stored in the checkpoint's sidecar as ``calibration`` (re-embedded into
the TorchScript file with the weights unchanged, and its readable copy rewritten), so that both
predictors get margins from their own measured error. ``cslstm/train.py`` stores the same at export.

Stored layout (metres)::

    calibration: {split, dataset_digest, n_samples, frames: [d_s, 2 d_s, ..., t_f],
                  cslstm: {lon: [...], lat: [...]}, frozen_time: {lon: [...], lat: [...]}}

:func:`stored_rmse` reads it back at every frame 1..horizon (linear between the stored points, 0 at now).
"""

from __future__ import annotations

import logging
import sys

import hydra
import numpy as np
from omegaconf import DictConfig

from cslstm import export as ex
from cslstm import metrics
from cslstm.export import CheckpointError
from datagen.dataset import DatasetError

log = logging.getLogger("cslstm.calibrate")

PREDICTORS = ("cslstm", "frozen_time")


def calibration(
    model,
    ds,
    *,
    frame_rate_hz: float,
    t_h: int,
    t_f: int,
    d_s: int,
    length_to_m: float,
    batch_size: int,
    velocity_frames: int = 1,
) -> dict:
    """Per-step validation RMSE (m) of ``model`` and of frozen time on the samples of ``ds`` (a
    :class:`cslstm.data.TrajectoryBatches`), at every model output point ``d_s, 2 d_s, ..., t_f``
    (``velocity_frames``: frozen time's, as :func:`cslstm.metrics.evaluate_split` takes it)."""
    frames = list(range(d_s, t_f + 1, d_s))
    res = metrics.evaluate_split(
        model,
        ds,
        horizons_s=tuple(f / frame_rate_hz for f in frames),
        frame_rate_hz=frame_rate_hz,
        t_h=t_h,
        t_f=t_f,
        d_s=d_s,
        length_to_m=length_to_m,
        velocity_frames=velocity_frames,
        batch_size=batch_size,
    )
    return {
        "frames": frames,
        "n_samples": int(res["n_samples"]),
        **{p: {"lon": res["rmse_lon_m"][p], "lat": res["rmse_lat_m"][p]} for p in PREDICTORS},
    }


def stored_rmse(sidecar: dict, predictor: str, horizon: int) -> np.ndarray | None:
    """``(horizon, 2)`` ``[lateral, longitudinal]`` RMSE (m) of ``predictor`` at frames 1..horizon from the
    sidecar's ``calibration`` (linear between its points, 0 at now); None where the sidecar has none."""
    cal = sidecar.get("calibration")
    if not cal or predictor not in cal:
        return None
    frames = np.r_[0.0, np.asarray(cal["frames"], dtype=float)]
    if frames[-1] < horizon:
        raise CheckpointError(
            f"the sidecar's calibration reaches {int(frames[-1])} frames, the horizon is {horizon}: "
            "recalibrate with python cslstm/calibrate.py"
        )
    k = np.arange(1, horizon + 1, dtype=float)
    cols = [np.interp(k, frames, np.r_[0.0, cal[predictor][axis]]) for axis in ("lat", "lon")]
    return np.stack(cols, axis=1)


def run(cfg: DictConfig) -> dict:
    from cslstm.data import check_metas, export_samples, length_to_m  # lightning

    path = str(cfg.checkpoint)
    model, side = ex.load(path)
    units = str(cfg.data.units)
    ex.check_against(side, path, grid=cfg.data.grid, frame_rate_hz=float(cfg.data.frame_rate_hz), units=units)
    meta = check_metas(cfg.data)
    ds, win = export_samples(cfg.data, side, str(cfg.split), " to calibrate on")
    cal = calibration(
        model,
        ds,
        frame_rate_hz=float(side["frame_rate_hz"]),
        t_h=win.t_h,
        t_f=win.t_f,
        d_s=win.d_s,
        length_to_m=length_to_m(units),
        velocity_frames=int(cfg.frozen_time.velocity_frames),
        batch_size=int(cfg.data.eval_batch_size),
    )
    cal = {"split": str(cfg.split), "dataset_digest": (meta or {}).get("digest"), **cal}
    ex.save_with_sidecar(model, path, side | {"calibration": cal})
    rate = int(round(float(side["frame_rate_hz"])))
    one_s = cal["frames"].index(rate) if rate in cal["frames"] else 0
    for p in PREDICTORS:
        r = cal[p]
        print(
            f"{p}: validation RMSE at {cal['frames'][one_s]} frames lon {r['lon'][one_s]:.3f} m lat "
            f"{r['lat'][one_s]:.3f} m, at {cal['frames'][-1]} frames lon {r['lon'][-1]:.3f} m "
            f"lat {r['lat'][-1]:.3f} m"
        )
    print(
        f"stored the calibration of {cal['n_samples']} {cfg.split} samples in '{path}' (the weights unchanged)"
    )
    return cal


@hydra.main(config_path="../conf", config_name="cslstm_calibrate", version_base=None)
def main(cfg: DictConfig) -> None:
    try:
        run(cfg)
    except (DatasetError, CheckpointError) as exc:
        sys.exit(f"error: {exc}")
    except OSError as exc:
        sys.exit(f"error: {exc.strerror or exc}: '{exc.filename}'" if exc.filename else f"error: {exc}")


if __name__ == "__main__":
    main()
