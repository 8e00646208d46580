"""python cslstm/calibrate.py [checkpoint=checkpoints/cslstm.pt] [data.root=data/sumo] [risks=[0.01,0.05]]

The closed loop's margins (docs/prediction.md), both fitted on the validation split and stored in the
checkpoint's sidecar as ``calibration`` (the weights unchanged):

- ``prediction.margin=risk``: the equal-risk margins (:mod:`cslstm.margins`) at each of ``risks``, per
  horizon point and tail (lateral, leader, follower): the CS-LSTM's as a scale of its own sigma (the
  most likely mode's, the ``1 - risk`` quantile of its error over sigma), frozen time's in metres per
  bin of the motion its history shows (``margins``: the lateral tail by ``|v_lat|``, the longitudinal ones
  by ``|a_lon|``, :func:`cslstm.baselines.observed_motion`);
- ``prediction.margin=rmse``: the validation RMSE per
horizon step, longitudinal and lateral, of the CS-LSTM's most likely maneuver *and* of frozen time
(:func:`cslstm.baselines.frozen_time`, the closed loop's constant-velocity predictor) on the very same
samples of the validation split, stored in the checkpoint's sidecar as ``calibration`` (re-embedded into
the TorchScript file with the weights unchanged, and its readable copy rewritten), so that both
predictors get margins from their own measured error. ``cslstm/train.py`` stores the same at export.

Stored layout (RMSE in metres)::

    calibration: {split, dataset_digest, n_samples, frames: [d_s, 2 d_s, ..., t_f],
                  cslstm: {lon: [...], lat: [...]}, frozen_time: {lon: [...], lat: [...]},
                  risk: {levels: [r_1, ...], frames: [d_s, ..., t_f],
                         observed: {velocity_frames, accel_frames, v_lat: m/s, a_lon: m/s^2},
                         cslstm: {unit: sigma, edges: {lat: [], leader: [], follower: []}, counts: {...},
                                  lat: [risk][bin][frame], leader: [...], follower: [...]},
                         frozen_time: {unit: m, edges: {lat: [|v_lat| m/s ...], leader: [|a_lon| m/s^2 ...],
                                       follower: [...]}, counts: {tail: [samples per bin]},
                                       lat: [risk][bin][frame], leader: [...], follower: [...]}}}

:func:`stored_rmse` reads the RMSE back at every frame 1..horizon (linear between the stored points, 0 at
now), :func:`cslstm.margins.stored_margins` one risk's margins. ``cslstm/train.py`` stores the RMSE at
export; the equal-risk margins come from this script alone.
"""

from __future__ import annotations

import logging
import sys

import hydra
import numpy as np
from omegaconf import DictConfig

from cslstm import export as ex
from cslstm import margins, metrics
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


def risk_calibration(errors: margins.SampleErrors, risks, observed: DictConfig | dict) -> dict:
    """The sidecar's ``calibration.risk`` (module docstring) from the validation samples' ``errors``:
    each predictor's margins at every risk of ``risks``; ``observed``: the binning (conf
    ``margins``: ``velocity_frames``, ``accel_frames``, ``v_lat_edges`` m/s, ``a_lon_edges`` m/s^2,
    ``min_samples``)."""
    levels = sorted(float(r) for r in risks)
    if not levels or not all(0.0 < r < 0.5 for r in levels):
        raise ValueError(
            f"risks must be probabilities in (0, 0.5), got {list(risks)}: e.g. risks=[0.01,0.05]"
        )
    lon = [float(v) for v in observed["a_lon_edges"]]
    edges = {
        "cslstm": {},
        "frozen_time": {"lat": [float(v) for v in observed["v_lat_edges"]], "leader": lon, "follower": lon},
    }
    for name, e in edges["frozen_time"].items():
        if any(b <= a for a, b in zip(e, e[1:], strict=False)):
            raise ValueError(f"margins: the {name} bin edges {e} do not increase")
    n_min = int(observed["min_samples"])
    return {
        "levels": levels,
        "frames": list(errors.frames),
        "observed": {
            "velocity_frames": int(observed["velocity_frames"]),
            "accel_frames": int(observed["accel_frames"]),
            "v_lat": "m/s",
            "a_lon": "m/s^2",
        },
        **{p: margins.fit(errors, p, levels, edges[p], n_min) for p in PREDICTORS},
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
    errors = margins.sample_errors(
        model,
        ds,
        frame_rate_hz=float(side["frame_rate_hz"]),
        t_h=win.t_h,
        t_f=win.t_f,
        d_s=win.d_s,
        length_to_m=length_to_m(units),
        velocity_frames=int(cfg.margins.velocity_frames),
        accel_frames=int(cfg.margins.accel_frames),
        batch_size=int(cfg.data.eval_batch_size),
    )
    cal["risk"] = risk_calibration(errors, list(cfg.risks), cfg.margins)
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
    risk = cal["risk"]
    for p in PREDICTORS:
        for tail in margins.TAILS:
            last = [round(row[-1], 2) for row in risk[p][tail][0]]
            print(
                f"{p} {tail} margin ({risk[p]['unit']}) at risk {risk['levels'][0]:g}, {risk['frames'][-1]} "
                f"frames, per bin {last} (samples {risk[p]['counts'][tail]})"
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
    except ValueError as exc:
        sys.exit(f"error: {str(exc).splitlines()[0]}")
    except OSError as exc:
        sys.exit(f"error: {exc.strerror or exc}: '{exc.filename}'" if exc.filename else f"error: {exc}")


if __name__ == "__main__":
    main()
