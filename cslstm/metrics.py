"""Evaluation sums and metrics: one implementation for validation, train.py's test table and evaluate.py.

``batch_sums`` runs the six maneuver modes of a model (the eager :class:`cslstm.model.CSLSTM` or its
TorchScript export) on one batch and returns sums over the batch; ``finish`` turns accumulated sums into
RMSE at the horizons (the most likely maneuver's mean, as the paper feeds the MPC, and the
probability-weighted mean of the modes), the six-mode mixture's NLL and the most likely mode's own NLL
per horizon, and the maneuver accuracies; :func:`maneuver_report` adds the classes' base rates and
confusion matrices (an accuracy of 0.99 says little where 99 % of the samples keep their lane).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from cslstm.baselines import frozen_time
from cslstm.model import bivariate_nll, mixture_nll

HORIZONS_S = (1, 2, 3, 4, 5)
LAT_CLASSES = ("keep", "left", "right")
"""Lateral maneuver classes in label order (datagen/labels.py: 1, 2, 3)."""
LON_CLASSES = ("normal", "braking")
"""Longitudinal maneuver classes in label order (datagen/labels.py: 1, 2)."""


@torch.no_grad()
def batch_sums(net, batch: dict) -> dict[str, torch.Tensor]:
    modes, lat_p, lon_p = net.predict_modes(
        batch["hist"], batch["nbrs"], batch["nbr_batch"], batch["nbr_cell"]
    )
    fut, mask = batch["fut"], batch["fut_mask"]
    n_lat = lat_p.shape[1]
    lat_hat = lat_p.argmax(1)
    lon_hat = lon_p.argmax(1)
    m = lon_hat * n_lat + lat_hat
    b = torch.arange(fut.shape[1], device=fut.device)
    ml = modes[m, :, b].transpose(0, 1)  # (T, B, 5)
    w = (lon_p.unsqueeze(2) * lat_p.unsqueeze(1)).reshape(lat_p.shape[0], -1)  # (B, 6)
    weighted = (modes[..., 0:2] * w.t().unsqueeze(1).unsqueeze(3)).sum(0)  # (T, B, 2)
    nll = mixture_nll(modes, lat_p, lon_p, fut)
    nll_ml = bivariate_nll(ml, fut)
    d = torch.float64
    return {
        "se_ml": (((ml[..., 0:2] - fut) ** 2).sum(-1) * mask).sum(1).to(d),
        "se_weighted": (((weighted - fut) ** 2).sum(-1) * mask).sum(1).to(d),
        "nll": (nll * mask).sum(1).to(d),
        "nll_ml": (nll_ml * mask).sum(1).to(d),
        "count": mask.sum(1).to(d),
        "lat_correct": (lat_hat == batch["lat"]).sum().to(d).reshape(1),
        "lon_correct": (lon_hat == batch["lon"]).sum().to(d).reshape(1),
        "n": torch.tensor([fut.shape[1]], dtype=d, device=fut.device),
        "lat_confusion": _confusion(batch["lat"], lat_hat, n_lat).to(d),
        "lon_confusion": _confusion(batch["lon"], lon_hat, lon_p.shape[1]).to(d),
        **axis_sums(ml[..., 0:2], fut, mask),
    }


def _confusion(true: torch.Tensor, pred: torch.Tensor, n: int) -> torch.Tensor:
    """Counts ``(n, n)``: rows the true class, columns the predicted one."""
    return torch.bincount(true.long() * n + pred.long(), minlength=n * n).reshape(n, n)


def maneuver_report(total: dict) -> dict:
    """Per maneuver axis: the classes, accuracy, each class's base rate (its share of the samples), the
    accuracy of always answering the most frequent class, and the confusion matrix (rows true, columns
    predicted)."""
    out = {}
    for axis, key, classes in (
        ("lateral", "lat_confusion", LAT_CLASSES),
        ("longitudinal", "lon_confusion", LON_CLASSES),
    ):
        c = total[key].double()
        n = float(c.sum())
        rates = (c.sum(1) / max(n, 1.0)).tolist()
        out[axis] = {
            "classes": list(classes),
            "accuracy": float(c.diagonal().sum()) / max(n, 1.0),
            "base_rate": rates,
            "majority_accuracy": max(rates),
            "confusion": [[int(v) for v in row] for row in c.tolist()],
        }
    return out


def axis_sums(mean: torch.Tensor, fut: torch.Tensor, mask: torch.Tensor) -> dict[str, torch.Tensor]:
    """Squared errors ``(T, 2)`` of the means per axis ``[lateral, longitudinal]``, summed over the batch."""
    return {"se_ml_axis": (((mean - fut) ** 2) * mask.unsqueeze(-1)).sum(1).to(torch.float64)}


def axis_rmse(se_axis, count, steps: list[int], length_to_m: float = 1.0) -> dict[str, list[float]]:
    """Longitudinal and lateral RMSE (m) at the horizons' ``steps`` from per-axis squared-error sums
    ``(T, 2)`` and counts ``(T,)`` (torch or numpy)."""
    se = np.asarray(se_axis, dtype=np.float64)
    cnt = np.maximum(np.asarray(count, dtype=np.float64), 1.0)
    r = np.sqrt(se / cnt[:, None]) * length_to_m
    return {"lon": [float(r[k, 1]) for k in steps], "lat": [float(r[k, 0]) for k in steps]}


def accumulate(total: dict | None, sums: dict) -> dict:
    if total is None:
        return {k: v.clone() for k, v in sums.items()}
    for k, v in sums.items():
        total[k] += v
    return total


def horizon_steps(horizons_s, frame_rate_hz: float, d_s: int, fut_len: int) -> list[int]:
    """Index into the (down-sampled) future of each horizon; the horizon must fall on a sample."""
    out = []
    for h in horizons_s:
        frames = h * frame_rate_hz
        if abs(frames - round(frames)) > 1e-6 or round(frames) % d_s or round(frames) // d_s > fut_len:
            raise ValueError(
                f"horizon {h} s ({frames} frames) is not a future sample with d_s={d_s}, t_f={fut_len * d_s}"
            )
        out.append(int(round(frames)) // d_s - 1)
    return out


def finish(total: dict, steps: list[int], length_to_m: float = 1.0) -> dict:
    """Metrics from accumulated sums: RMSE in metres, NLL in nats with positions in metres."""
    cnt = total["count"].clamp_min(1.0)

    def at(v):
        return [float(v[s]) for s in steps]

    rmse_ml = torch.sqrt(total["se_ml"] / cnt) * length_to_m
    rmse_w = torch.sqrt(total["se_weighted"] / cnt) * length_to_m
    # A density per unit^2 -> per m^2: NLL_m = NLL_unit + 2 log(m per unit).
    shift = 2.0 * math.log(length_to_m)
    nll = total["nll"] / cnt + shift
    nll_ml = total["nll_ml"] / cnt + shift
    n = float(total["n"][0])
    valid = total["count"] > 0
    return {
        "rmse_ml": at(rmse_ml),
        "rmse_weighted": at(rmse_w),
        "nll": at(nll),
        "nll_ml": at(nll_ml),
        "nll_mean": float((total["nll"].sum() / total["count"].sum().clamp_min(1.0)) + shift),
        "rmse_mean": float(sum(at(rmse_ml)) / len(steps)),
        "counts": [int(total["count"][s]) for s in steps],
        "lat_acc": float(total["lat_correct"][0]) / max(n, 1.0),
        "lon_acc": float(total["lon_correct"][0]) / max(n, 1.0),
        "n_samples": int(n),
        "any_valid": bool(valid.any()),
    }


def evaluate_split(
    model,
    ds,
    *,
    horizons_s=HORIZONS_S,
    frame_rate_hz: float = 10.0,
    t_h: int = 30,
    t_f: int = 50,
    d_s: int = 2,
    length_to_m: float = 1.0,
    velocity_frames: int = 1,
    batch_size: int = 512,
) -> dict:
    """CS-LSTM (``model``: eager or TorchScript) against frozen time on every sample of ``ds``
    (a :class:`cslstm.data.TrajectoryBatches`): the metrics.json layout of cslstm/evaluate.py."""
    steps = horizon_steps(horizons_s, frame_rate_hz, d_s, t_f // d_s)
    frames = [int(round(h * frame_rate_hz)) for h in horizons_s]
    total = None
    ft_se = np.zeros((t_f, 2))
    ft_cnt = np.zeros(t_f)
    for lo in range(0, len(ds), batch_size):
        ids = np.arange(lo, min(lo + batch_size, len(ds)))
        total = accumulate(total, batch_sums(model, ds[ids]))
        hist, fut, mask = ds.full_rate(ids, t_h, t_f)
        err = ((frozen_time(hist, t_f, velocity_frames) - fut) ** 2) * mask[..., None]
        ft_se += err.sum(0)
        ft_cnt += mask.sum(0)
    if total is None:
        raise ValueError("no samples to evaluate")
    m = finish(total, steps, length_to_m)
    ft = [float(np.sqrt(ft_se[f - 1].sum() / max(ft_cnt[f - 1], 1.0)) * length_to_m) for f in frames]
    cs_axis = axis_rmse(total["se_ml_axis"].cpu(), total["count"].cpu(), steps, length_to_m)
    ft_axis = axis_rmse(ft_se, ft_cnt, [f - 1 for f in frames], length_to_m)
    return {
        "horizons_s": list(horizons_s),
        "rmse_lon_m": {"cslstm": cs_axis["lon"], "frozen_time": ft_axis["lon"]},
        "rmse_lat_m": {"cslstm": cs_axis["lat"], "frozen_time": ft_axis["lat"]},
        "rmse_m": {"cslstm": m["rmse_ml"], "cslstm_weighted": m["rmse_weighted"], "frozen_time": ft},
        "nll": {
            "cslstm": m["nll"],  # the six-mode mixture, weighted by the maneuver probabilities
            "cslstm_most_likely": m["nll_ml"],  # the most likely mode's own Gaussian (what the MPC uses)
            "units": "nats, positions in m",
        },
        "maneuver_accuracy": {"lateral": m["lat_acc"], "longitudinal": m["lon_acc"]},
        "maneuvers": maneuver_report(total),
        "n_samples": m["n_samples"],
        "samples_per_horizon": m["counts"],
    }


def table(metrics: dict) -> str:
    """The test table as markdown."""
    r = metrics["rmse_m"]
    lines = [
        "| horizon | CS-LSTM RMSE (m) | CS-LSTM weighted (m) | frozen time RMSE (m) | CS-LSTM / frozen "
        "| NLL six-mode mixture | NLL most likely mode |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    nll = metrics["nll"]
    for i, h in enumerate(metrics["horizons_s"]):
        ratio = r["cslstm"][i] / r["frozen_time"][i] if r["frozen_time"][i] > 0 else float("nan")
        lines.append(
            f"| {h} s | {r['cslstm'][i]:.3f} | {r['cslstm_weighted'][i]:.3f} | {r['frozen_time'][i]:.3f} | "
            f"{ratio:.2f} | {nll['cslstm'][i]:.2f} | {nll['cslstm_most_likely'][i]:.2f} |"
        )
    acc = metrics["maneuver_accuracy"]
    lines.append("")
    lines.append(
        f"{metrics['n_samples']} test samples; maneuver accuracy lateral {acc['lateral']:.3f}, "
        f"longitudinal {acc['longitudinal']:.3f}. CS-LSTM = the most likely maneuver's mean (what the MPC uses); "
        "weighted = probability-weighted mean of the six modes; NLL in nats with positions in m, of the "
        "six-mode mixture and of the most likely mode's Gaussian alone."
    )
    if "maneuvers" in metrics:
        lines += ["", maneuver_table(metrics["maneuvers"])]
    return "\n".join(lines)


def maneuver_table(maneuvers: dict) -> str:
    """Markdown: per maneuver axis, accuracy against always answering the most frequent class, each
    class's base rate and the confusion matrix (rows true, columns predicted)."""
    lines = []
    for axis, m in maneuvers.items():
        rates = ", ".join(f"{c} {r:.3f}" for c, r in zip(m["classes"], m["base_rate"], strict=True))
        lines.append(
            f"{axis} maneuver: accuracy {m['accuracy']:.3f} (the most frequent class alone: "
            f"{m['majority_accuracy']:.3f}); base rates {rates}"
        )
        lines.append("")
        lines.append("| true \\ predicted | " + " | ".join(m["classes"]) + " |")
        lines.append("|---|" + "---:|" * len(m["classes"]))
        for c, row in zip(m["classes"], m["confusion"], strict=True):
            lines.append(f"| {c} | " + " | ".join(str(v) for v in row) + " |")
        lines.append("")
    return "\n".join(lines).rstrip()


def axis_table(metrics: dict) -> str:
    """The test table's longitudinal / lateral breakdown (most likely maneuver's mean and frozen time)."""
    lon, lat = metrics["rmse_lon_m"], metrics["rmse_lat_m"]
    lines = [
        "| horizon | CS-LSTM lon (m) | frozen time lon (m) | lon ratio "
        "| CS-LSTM lat (m) | frozen time lat (m) | lat ratio |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for i, h in enumerate(metrics["horizons_s"]):
        cells = []
        for axis in (lon, lat):
            c, f = axis["cslstm"][i], axis["frozen_time"][i]
            cells += [f"{c:.3f}", f"{f:.3f}", f"{c / f:.2f}" if f > 0 else "-"]
        lines.append(f"| {h} s | " + " | ".join(cells) + " |")
    return "\n".join(lines)


@torch.no_grad()
def unannounced_braking(
    model,
    ds,
    *,
    horizons_s=HORIZONS_S,
    frame_rate_hz: float = 10.0,
    t_h: int = 30,
    t_f: int = 50,
    d_s: int = 2,
    quiet_accel: float = 0.1,
    brake_accel: float = 1.0,
    velocity_frames: int = 1,
    batch_size: int = 512,
) -> dict:
    """How much of the longitudinal error comes from slow-downs nothing in the target's history announces:
    among the samples with the whole ``t_f`` future, those whose speed changed by less than ``quiet_accel``
    (m/s^2) between any two frames of the last second and which brake harder than ``brake_accel`` within
    ``t_f``. Per horizon: their share of the samples, of frozen time's and of CS-LSTM's squared error, CS-LSTM
    / frozen time on them, and the ratio CS-LSTM would have were it exact on every other sample. Positions in
    the dataset's units; the accelerations use its frame rate, in its length unit per s^2."""
    dt = 1.0 / frame_rate_hz
    frames = [int(round(h * frame_rate_hz)) for h in horizons_s]
    full = np.flatnonzero(ds.index.last_col - ds.index.col >= t_f)
    cs_se, ft_se, flag = [], [], []
    for lo in range(0, len(full), batch_size):
        ids = full[lo : lo + batch_size]
        b = ds[ids]
        fut, _, _ = model(b["hist"], b["nbrs"], b["nbr_batch"], b["nbr_cell"])
        hist, truth, _ = ds.full_rate(ids, t_h, t_f)
        lon_cs = fut[:, :, 1].double().numpy().T[:, [f // d_s - 1 for f in frames]] + hist[:, -1:, 1]
        lon_ft = frozen_time(hist, t_f, velocity_frames)[:, [f - 1 for f in frames], 1]
        lon_true = truth[:, [f - 1 for f in frames], 1]
        cs_se.append((lon_cs - lon_true) ** 2)
        ft_se.append((lon_ft - lon_true) ** 2)
        past = np.diff(hist[:, -int(round(frame_rate_hz)) - 2 :, 1], 2, axis=1) / dt**2
        ahead = np.diff(np.concatenate([hist[:, -2:, 1], truth[:, :, 1]], 1), 2, axis=1) / dt**2
        flag.append((np.abs(past).max(1) < quiet_accel) & (ahead.min(1) < -brake_accel))
    cs, ft, m = np.concatenate(cs_se), np.concatenate(ft_se), np.concatenate(flag)
    out = {"horizons_s": list(horizons_s), "share_of_samples": float(m.mean()) if len(m) else math.nan}
    for key, f in (
        ("share_of_frozen_time_se", lambda j: ft[m, j].sum() / ft[:, j].sum()),
        ("share_of_cslstm_se", lambda j: cs[m, j].sum() / cs[:, j].sum()),
        ("cslstm_over_frozen_time_on_them", lambda j: np.sqrt(cs[m, j].mean() / ft[m, j].mean())),
        ("cslstm_over_frozen_time_if_exact_elsewhere", lambda j: np.sqrt(cs[m, j].sum() / ft[:, j].sum())),
    ):
        out[key] = [float(f(j)) if m.any() else math.nan for j in range(len(frames))]
    out["n_samples"] = int(len(m))
    out["rule"] = (
        f"whole {t_f}-frame future; |a| < {quiet_accel} over the last second; a < -{brake_accel} ahead"
    )
    return out


def unannounced_table(u: dict) -> str:
    """:func:`unannounced_braking` as markdown."""
    lines = [
        f"unannounced braking ({u['rule']}): {100 * u['share_of_samples']:.1f} % of {u['n_samples']} samples",
        "| horizon | share of frozen time's SE | share of CS-LSTM's SE | CS-LSTM / frozen on them | "
        "CS-LSTM / frozen if exact elsewhere |",
        "|---:|---:|---:|---:|---:|",
    ]
    keys = (
        "share_of_frozen_time_se",
        "share_of_cslstm_se",
        "cslstm_over_frozen_time_on_them",
        "cslstm_over_frozen_time_if_exact_elsewhere",
    )
    for i, h in enumerate(u["horizons_s"]):
        lines.append(f"| {h} s | " + " | ".join(f"{u[k][i]:.2f}" for k in keys) + " |")
    return "\n".join(lines)
