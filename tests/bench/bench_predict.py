"""Benchmark: the closed loop's CS-LSTM call on recorded traffic, per backend and number of targets.

    python tests/bench/bench_predict.py [--checkpoint checkpoints/cslstm.pt] [--root data/sumo] [--calls 200]
        [--targets 1,5,10,20,40] [--backends torchscript,onnxruntime] [--threads 1]

Scenes are frames of the recorded train split (``PerceivedScene.from_split``: every vehicle there with its
last 30 frames), in the densest flow; each call predicts the scene's first ``n`` observed vehicles with
all their grid neighbours, with every maneuver mode (``keep_modes``: what the loop's default
``prediction.use=modes`` asks for). Per backend (``CSLSTMPredictor`` ``backend``, :data:`BACKENDS`) and
target count, side by side in one run (the backends and counts interleaved call by call, so load hits all
alike): ``predict`` whole (social grid, inputs, call, interpolation to 0.1 s) median and p99, and the largest
difference of its positions (every mode's, m) to the TorchScript backend on the same scenes.

Without a dataset it records a short one; without the checkpoint it exports an untrained model of the
configured shape (same cost). Target: 20 targets <= 2 ms median and >= 5 x faster than the TorchScript
backend; differences <= 1e-4 m. One JSON object last: ``predict_20_ms_median`` (the fastest backend,
``loop_backend``), ``predict_20_ms_median_torchscript``, ``predict_max_abs_diff_m``, ``config_backend``
(conf/predictor/cslstm.yaml's) and the table.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def checkpoint_path(path: Path, cfg) -> Path:
    if path.exists():
        return path
    from cslstm import export as ex
    from cslstm.model import CSLSTM

    out = Path(tempfile.mkdtemp(prefix="bench-predict-")) / "cslstm.pt"
    print(f"{path} missing; exporting an untrained model of the configured shape to {out}", file=sys.stderr)
    d = cfg.data
    net = CSLSTM(
        cells=int(d.grid.cells),
        hist_len=d.t_h // d.d_s + 1,
        fut_len=d.t_f // d.d_s,
        d_s=int(d.d_s),
        **{k: v for k, v in cfg.model.items() if k != "_target_"},
    )
    grid = {k: d.grid[k] for k in ("cells", "cell_length", "lanes", "left_step")}
    ex.export(
        net,
        out,
        {
            "grid": grid,
            "t_h": int(d.t_h),
            "t_f": int(d.t_f),
            "d_s": int(d.d_s),
            "frame_rate_hz": float(d.frame_rate_hz),
            "units": {"length": str(d.units)},
            "model": {},
        },
    )
    return out


def timed(fn, n: int) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def stats(ms: list[float]) -> dict:
    return {"median_ms": round(statistics.median(ms), 3), "p99_ms": round(float(np.percentile(ms, 99)), 3)}


def busiest_scenes(split, road, n_min: int, scene_type) -> list:
    """Up to 20 frames of the busiest dataset with at least ``n_min`` vehicles observed now:
    ``[(scene, their ids)]``; exits with one line where there is none."""
    ds_ids, n_rows = np.unique(split.traj[:, 0].astype(np.int64), return_counts=True)
    busiest = int(ds_ids[np.argmax(n_rows)])
    frames = np.unique(split.traj[split.traj[:, 0] == busiest, 2].astype(np.int64))
    rng = np.random.default_rng(0)
    scenes = []
    for f in rng.permutation(frames):
        sc = scene_type.from_split(split, busiest, int(f), road)
        now = np.flatnonzero(np.all(np.isfinite(sc.history[:, -1]), axis=1))
        if len(now) >= n_min:
            scenes.append((sc, sc.ids[now]))
        if len(scenes) >= 20:
            break
    if not scenes:
        sys.exit(f"error: no recorded frame with {n_min} vehicles observed; record more or lower --targets")
    return scenes


def max_difference(preds: dict, backends: list[str], scenes: list, counts: list[int]) -> float:
    """The largest difference (m) of any backend's positions (every mode's) to TorchScript's on the same
    scenes, untimed (it also builds each backend); exits where a backend predicts where TorchScript does not."""
    diff = 0.0
    for sc, ids in scenes:  # untimed: builds each backend, and the differences on every scene
        for n in counts:
            ref = preds["torchscript"].predict(sc, ids[:n])
            for b in backends[1:]:
                got = preds[b].predict(sc, ids[:n])
                for key in ("positions", "mode_positions"):
                    a, c = getattr(ref, key), getattr(got, key)
                    if not np.array_equal(np.isnan(a), np.isnan(c)):
                        sys.exit(f"error: backend {b} predicts where torchscript does not ({key})")
                    diff = max(diff, float(np.nanmax(np.abs(a - c), initial=0.0)))
    return diff


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoint", default=str(ROOT / "checkpoints" / "cslstm.pt"))
    ap.add_argument("--root", default=str(ROOT / "data" / "sumo"))
    ap.add_argument("--calls", type=int, default=200, help="timed calls per backend and target count")
    ap.add_argument("--targets", default="1,5,10,20,40")
    ap.add_argument("--backends", default="torchscript,onnxruntime")
    ap.add_argument("--threads", type=int, default=1, help="intra-op threads of every backend (the loop's)")
    args = ap.parse_args()
    counts = [int(v) for v in args.targets.split(",") if v]
    backends = [b for b in args.backends.split(",") if b]
    if backends[0] != "torchscript":
        sys.exit("error: --backends must start with torchscript (the reference)")

    from hydra.utils import instantiate

    import controller.experiment.config  # noqa: F401 - registers the configs' resolvers
    from controller.loop.scene import PerceivedScene
    from datagen.dataset import load_split
    from tests.bench.bench_train import dataset_root
    from tests.conftest import compose_config

    cfg = compose_config("train")
    ckpt = checkpoint_path(Path(args.checkpoint), cfg)
    root = dataset_root(Path(args.root))
    road = instantiate(compose_config("record").road)
    split = load_split(root, "train")  # its frames are dense enough for 40 targets
    # the closed loop's predictor (conf/predictor/cslstm.yaml) on this checkpoint and the data's grid
    conf = compose_config("evaluate").predictors.cslstm
    make = instantiate(conf, _partial_=True)
    grid = instantiate(cfg.data.grid)
    preds = {}
    for b in backends:
        try:
            preds[b] = make(checkpoint=ckpt, grid=grid, num_threads=args.threads, backend=b)
        except ImportError as exc:  # an optional backend not installed: timed without it
            print(f"skipping backend {b}: {exc}", file=sys.stderr)
    backends = list(preds)
    for p in preds.values():
        p.keep_modes = True

    scenes = busiest_scenes(split, road, max(counts), PerceivedScene)
    diff = max_difference(preds, backends, scenes, counts)
    ms = {(b, n): [] for b in backends for n in counts}
    for i in range(args.calls):
        sc, ids = scenes[i % len(scenes)]
        for n in counts:
            for b in backends:
                t0 = time.perf_counter()
                preds[b].predict(sc, ids[:n])
                ms[(b, n)].append((time.perf_counter() - t0) * 1e3)
    table = {b: {str(n): stats(ms[(b, n)]) for n in counts} for b in backends}
    ref = preds["torchscript"]
    # neighbour histories the encoder runs beside the targets' (the model's arithmetic grows with them)
    neighbours = {
        str(n): float(np.median([ref.inputs(sc, sc.rows(ids[:n]))[1].shape[1] for sc, ids in scenes]))
        for n in counts
    }
    loop = min(backends, key=lambda b: statistics.median(ms[(b, 20)]) if 20 in counts else 0.0)
    out = {
        "checkpoint": str(ckpt),
        "scenes": len(scenes),
        "threads": args.threads,
        "load_avg_1min": round(os.getloadavg()[0], 2),
        "cpus": os.cpu_count(),
        "backends": table,
        "neighbours_median": neighbours,
        "loop_backend": loop,
        "config_backend": str(conf.backend),
        "predict_max_abs_diff_m": diff,
        "target_ms": 2.0,
        "target_speedup": 5.0,
        "target_diff_m": 1e-4,
    }
    if 20 in counts:
        m20 = statistics.median(ms[(loop, 20)])
        t20 = statistics.median(ms[("torchscript", 20)])
        out.update(
            predict_20_ms_median=round(m20, 3),
            predict_20_ms_median_torchscript=round(t20, 3),
            predict_20_speedup=round(t20 / m20, 2),
        )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
