"""Benchmark: latency of the closed loop's CS-LSTM call on recorded traffic.

    python tests/bench/bench_predict.py [--checkpoint checkpoints/cslstm.pt] [--root data/sumo] [--calls 500]

Scenes are frames of the recorded test split (``PerceivedScene.from_split``: every vehicle there with its
last 30 frames), in the densest flow. Each call predicts 5 target vehicles (what the controller asks for:
three leaders and two followers) with all their grid neighbours, in one batched TorchScript call:

- ``model_call``: the TorchScript forward alone (inputs built beforehand);
- ``predict``: ``CSLSTMPredictor.predict`` whole (social grid, inputs, call, interpolation to 0.1 s);
- ``model_call_1``: the forward for a single target, for scale.

Without a dataset it records a short one; without the checkpoint it exports an untrained model of the
configured shape (same cost). Target: ``model_call`` median <= 3 ms. One JSON object last.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoint", default=str(ROOT / "checkpoints" / "cslstm.pt"))
    ap.add_argument("--root", default=str(ROOT / "data" / "sumo"))
    ap.add_argument("--calls", type=int, default=500)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    from hydra.utils import instantiate

    import controller.experiment.config  # noqa: F401  (the resolvers conf/evaluate.yaml interpolates)
    from controller.loop.scene import PerceivedScene
    from datagen.dataset import load_split
    from tests.bench.bench_train import dataset_root
    from tests.conftest import compose_config

    cfg = compose_config("train")
    ckpt = checkpoint_path(Path(args.checkpoint), cfg)
    root = dataset_root(Path(args.root))
    rec = compose_config("record")
    road = instantiate(rec.road)
    split = load_split(root, "test")
    # the closed loop's predictor (conf/predictor/cslstm.yaml) on this checkpoint and the data's grid;
    # num_threads=None leaves torch's thread setting (--threads) alone
    make = instantiate(compose_config("evaluate").predictors.cslstm, _partial_=True)
    pred = make(checkpoint=ckpt, grid=instantiate(cfg.data.grid), num_threads=None)

    # Scenes: frames of the busiest dataset, each with 5 targets that have a full history.
    ds_ids, counts = np.unique(split.traj[:, 0].astype(np.int64), return_counts=True)
    busiest = int(ds_ids[np.argmax(counts)])
    frames = np.unique(split.traj[split.traj[:, 0] == busiest, 2].astype(np.int64))
    rng = np.random.default_rng(0)
    scenes = []
    for f in rng.permutation(frames):
        sc = PerceivedScene.from_split(split, busiest, int(f), road)
        full = np.flatnonzero(np.all(np.isfinite(sc.history), axis=(1, 2)))
        if len(full) >= 5:
            scenes.append((sc, sc.ids[rng.choice(full, 5, replace=False)]))
        if len(scenes) >= 50:
            break
    if not scenes:
        sys.exit("error: no recorded frame with 5 fully observed vehicles; record a longer dataset")
    inputs = [pred.inputs(sc, sc.rows(t)) for sc, t in scenes]
    singles = [pred.inputs(sc, sc.rows(t[:1])) for sc, t in scenes]
    n_nbrs = [int(x[1].shape[1]) for x in inputs]
    k = iter(range(10**9))

    def call(xs):
        def run():
            with torch.inference_mode():
                pred.model(*xs[next(k) % len(xs)])

        return run

    def whole():
        sc, t = scenes[next(k) % len(scenes)]
        pred.predict(sc, t)

    for fn in (call(inputs), call(singles), whole):
        timed(fn, 20)  # warm-up (TorchScript profiles and optimises its first calls)
    res = {
        "model_call": stats(timed(call(inputs), args.calls)),
        "predict": stats(timed(whole, args.calls)),
        "model_call_1": stats(timed(call(singles), args.calls)),
    }
    print(
        json.dumps(
            {
                "checkpoint": str(ckpt),
                "targets": 5,
                "neighbours_median": float(np.median(n_nbrs)),
                "scenes": len(scenes),
                "torch_threads": torch.get_num_threads(),
                **res,
                "target_median_ms": 3.0,
            }
        )
    )


if __name__ == "__main__":
    main()
