"""Benchmark: CS-LSTM training throughput at the paper's configuration, against a reference-style step.

    python tests/bench/bench_train.py [--root data/sumo] [--steps 60] [--repeats 3] [--threads 0]

Both run side by side on the same real recorded batches (3 x 49 grid, 30 history / 50 future frames,
d_s = 2, batch 128, the model sizes of conf/model/cslstm.yaml), interleaved so machine noise hits both:

- ``ours``: the training step as ``cslstm/module.py`` runs it, data loading included (the vectorised batch
  gather of ``cslstm/data.py``, the sparse social convolution and the precomputed decoder projection,
  ``cslstm.module.training_loss`` of the NLL phase, backward, Adam);
- ``reference``: the model step alone (batch already gathered) as Deo & Trivedi's code computes it, with
  the same sizes and the reference's positions-only input: target and neighbour histories through the
  encoder separately, the dense social tensor, ``nn.LSTM`` decoding the repeated encoding, the same loss,
  backward and Adam.

Without ``data/sumo`` (``python datagen/record.py``) it records a short dataset first. Target:
``ours`` at least 5x the reference's samples/s.
Prints one JSON object as its last line.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch
from torch.nn import functional as F

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def dataset_root(root: Path) -> Path:
    if (root / "TrainSet.npz").exists() or (root / "TrainSet.mat").exists():
        return root
    from datagen.job import record
    from tests.conftest import SHORT_RECORDING, compose_config

    out = Path(tempfile.mkdtemp(prefix="bench-train-")) / "sumo"
    print(f"{root} has no dataset; recording a short one into {out}", file=sys.stderr)
    record(
        compose_config(
            "record",
            [o for o in SHORT_RECORDING if not o.startswith("duration")] + ["duration=200", f"out_dir={out}"],
        )
    )
    return out


def reference_batch(b: dict) -> dict:
    """A gathered batch as the reference's loader gives it: full histories, so the unobserved points
    (NaN, partial histories) are zeros of the same shape (the same work for the step)."""
    return {**b, "hist": torch.nan_to_num(b["hist"]), "nbrs": torch.nan_to_num(b["nbrs"])}


def reference_step(net, b, opt) -> float:
    """One step computed the way the reference implementation does (same parameters as ``net``)."""
    from cslstm.model import masked_nll

    bsz = b["hist"].shape[1]
    _, (h_hist, _) = net.enc_lstm(F.leaky_relu(net.ip_emb(b["hist"] / net.input_scale), 0.1))
    _, (h_nbr, _) = net.enc_lstm(F.leaky_relu(net.ip_emb(b["nbrs"] / net.input_scale), 0.1))

    hist_enc = F.leaky_relu(net.dyn_emb(h_hist[0]), 0.1)
    soc = net.social_tensor(h_nbr[0], b["nbr_batch"], b["nbr_cell"], bsz)  # dense (B, 64, 49, 3)
    soc = net.soc_maxpool(F.leaky_relu(net.conv_3x1(F.leaky_relu(net.soc_conv(soc), 0.1)), 0.1))
    enc = torch.cat([soc.reshape(bsz, -1), hist_enc], 1)
    lat_logit, lon_logit = net.op_lat(enc), net.op_lon(enc)
    man = torch.cat([enc, F.one_hot(b["lat"], 3).float(), F.one_hot(b["lon"], 2).float()], 1)
    h_dec, _ = net.dec_lstm(man.repeat(net.fut_len, 1, 1))
    pred = net._output(h_dec, b["hist"], 1)
    loss = (
        masked_nll(pred, b["fut"], b["fut_mask"])
        + F.cross_entropy(lat_logit, b["lat"])
        + F.cross_entropy(lon_logit, b["lon"])
    )
    opt.zero_grad()
    loss.backward()
    opt.step()
    return float(loss.detach())


def our_step(net, ds, ids, opt, mean_loss: str) -> float:
    from cslstm.module import training_loss

    loss = training_loss(net, ds[ids], pretraining=False, mean_loss=mean_loss)["loss"]
    opt.zero_grad()
    loss.backward()
    opt.step()
    return float(loss.detach())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--root", default=str(ROOT / "data" / "sumo"))
    ap.add_argument("--steps", type=int, default=60, help="steps per timed block")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    from cslstm.data import BatchSampler, load_batches
    from cslstm.model import CSLSTM
    from tests.conftest import compose_config

    root = dataset_root(Path(args.root))
    cfg = compose_config("train", [f"data.root={root}"])
    ds = load_batches(cfg.data, "train")
    norm = ds.normalisation()
    model_kw = {k: v for k, v in cfg.model.items() if k != "_target_"}

    def make(**kw):
        torch.manual_seed(0)
        net = CSLSTM(
            cells=int(cfg.data.grid.cells),
            hist_len=ds.win.hist_len,
            fut_len=ds.win.fut_len,
            d_s=ds.win.d_s,
            last_step=ds.win.last_step,
            sigma_min=float(cfg.data.sigma_min),
            input_scale=norm["input_scale"],
            output_scale=norm["output_scale_residual"],
            velocity_scale=norm["velocity_scale"],
            **{**model_kw, **kw},
        )
        return net, torch.optim.Adam(net.parameters(), lr=1e-4, fused=True)  # as conf/module/cslstm.yaml

    net, opt = make()  # the project's configuration (conf/model/cslstm.yaml, conf/train.yaml)
    # the reference's input: positions only, no observed flag (it has no partial histories)
    ref_net, ref_opt = make(velocity_input=False, history_mask=False)
    bs = int(cfg.data.batch_size)
    sampler = iter(BatchSampler(len(ds), bs, shuffle=True, seed=0, drop_last=True))
    batches = [next(sampler) for _ in range(args.steps)]
    pre = [reference_batch(ds[i]) for i in batches]  # the reference is timed on already gathered batches
    for i in range(min(3, args.steps)):  # warm-up
        our_step(net, ds, batches[i], opt, str(cfg.module.mean_loss))
        reference_step(ref_net, pre[i], ref_opt)
    ours, ref = [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        for i in batches:
            our_step(net, ds, i, opt, str(cfg.module.mean_loss))
        ours.append(args.steps * bs / (time.perf_counter() - t0))
        t0 = time.perf_counter()
        for b in pre:
            reference_step(ref_net, b, ref_opt)
        ref.append(args.steps * bs / (time.perf_counter() - t0))
    o, r = statistics.median(ours), statistics.median(ref)
    print(
        json.dumps(
            {
                "batch_size": bs,
                "grid": f"3x{int(cfg.data.grid.cells)}",
                "t_h": ds.win.t_h,
                "t_f": ds.win.t_f,
                "d_s": ds.win.d_s,
                "torch_threads": torch.get_num_threads(),
                "train_samples": len(ds),
                "ours_samples_per_s": round(o, 1),
                "reference_model_step_samples_per_s": round(r, 1),
                "speedup": round(o / r, 2),
                "target_speedup": 5.0,
                "mean_loss": str(cfg.module.mean_loss),
                "velocity_input": bool(cfg.model.velocity_input),
            }
        )
    )


if __name__ == "__main__":
    main()
