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
from dataclasses import dataclass

import numpy as np
import torch

from cslstm.anticipation import class_report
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
    predicted), each class's recall and precision."""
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
            **class_report(c.numpy()),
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
        if "recall" in m:
            pr = ", ".join(
                f"{c} {r:.2f} / {p:.2f}"
                for c, r, p in zip(m["classes"], m["recall"], m["precision"], strict=True)
            )
            lines.append(f"recall / precision: {pr}")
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


FA_RATES = (0.01, 0.05)
"""The false-alarm rates at which the anticipation triggers are compared (README, Evaluation: anticipation)."""


@torch.no_grad()
def anticipation_report(
    model,
    ds,
    *,
    frame_rate_hz: float = 10.0,
    t_h: int = 30,
    t_f: int = 50,
    d_s: int = 2,
    velocity_frames: int = 1,
    footprint_s: float = 3.0,
    lookback_s: float = 5.0,
    onset: float = 0.05,
    max_keep: int = 20000,
    seed: int = 0,
    batch_size: int = 512,
) -> dict:
    """How early the CS-LSTM (its lateral head's probability, and its most likely path's footprint) and
    frozen time (its path's footprint) announce the lane changes of ``ds`` (:mod:`cslstm.anticipation`):
    every change of a sampled vehicle's lane id between two of its consecutive samples is a lane change,
    its crossing the first frame whose lateral position is past the line halfway between the two lanes'
    centers (each lane's median lateral position on its lane-keeping samples), its onset the start of the
    lateral motion more than ``onset`` (dataset unit) off the old lane's center; its samples are the
    vehicle's within ``lookback_s`` before the crossing (after any previous crossing). Up to ``max_keep``
    lane-keeping samples (seeded) give the false-alarm rates. Footprint: the path within ``footprint_s``."""
    from cslstm import anticipation as an

    ev = _lane_change_events(ds, frame_rate_hz, lookback_s, onset)
    keep_ids = np.flatnonzero(ev.keep)
    if len(keep_ids) > max_keep:
        keep_ids = np.sort(np.random.default_rng(seed).choice(keep_ids, max_keep, replace=False))
    kl, kt = _keep_lines(keep_ids, ev)
    n_fp = int(round(footprint_s * frame_rate_hz))
    ids = np.concatenate([ev.samples, keep_ids])
    prob, paths = _trigger_inputs(model, ds, ids, n_fp, t_h, t_f, d_s, velocity_frames, batch_size)
    n_ev = len(ev.samples)
    ev_cls = ev.cls[ev.event]
    ev_line, ev_tow = ev.lines[ev.event], ev.sides[ev.event]
    scores = {"cslstm": (prob[np.arange(n_ev), ev_cls], np.maximum(prob[n_ev:, 1], prob[n_ev:, 2]))}
    for name, path in paths.items():
        ev_d = an.footprint_depth(path[:n_ev], ev_line, ev_tow)
        kp = path[n_ev:]
        k_d = np.maximum(
            an.footprint_depth(kp, kl[:, 0], kt[:, 0]), an.footprint_depth(kp, kl[:, 1], kt[:, 1])
        )
        scores[f"{name}_footprint" if name == "cslstm" else name] = (ev_d, k_d)
    ttc = ev.t_c[ev.event] - ev.t
    out: dict = {name: _trigger_summary(ev, ev_s, k_s, ttc) for name, (ev_s, k_s) in scores.items()}
    hat = prob[:n_ev].argmax(1) if n_ev else np.zeros(0, np.int64)
    out["lateral_recall_by_time_to_crossing"] = {
        f"{lo:g}-{hi:g}s": float(np.mean(hat[m] == ev_cls[m]))
        if (m := (ttc > lo) & (ttc <= hi)).any()
        else math.nan
        for lo, hi in an.TTC_BINS_S
    }
    motion = ev.t_c - ev.t_0
    out["n_lane_changes"] = int(len(ev.t_c))
    out["n_lane_changes_by_class"] = {c: int(np.sum(ev.cls == i)) for i, c in enumerate(LAT_CLASSES) if i}
    out["n_keep_samples"] = int(len(keep_ids))
    out["lateral_motion_before_crossing_s_median"] = float(np.median(motion)) if len(motion) else math.nan
    out["rule"] = (
        f"trigger: first sample before the crossing from which the score stays >= the threshold, within "
        f"{lookback_s:g} s; footprint: the path's center past the lane line within {footprint_s:g} s; "
        "false alarms: the same scores on lane-keeping samples towards either neighbour lane; not announced "
        "counts 0 s"
    )
    return out


@dataclass
class LaneChangeEvents:
    """The lane changes of a dataset's samples (:func:`_lane_change_events`): per change its crossing
    ``t_c`` and onset ``t_0`` (s), class (``lat``), lane line and direction (+1: towards larger lateral
    positions); per sample before a change its index (``samples``), time (``t``, s) and change
    (``event``); the lane-keeping samples (``keep``), lane centers and each sample's dataset and lane."""

    t_c: np.ndarray
    t_0: np.ndarray
    cls: np.ndarray
    lines: np.ndarray
    sides: np.ndarray
    samples: np.ndarray
    t: np.ndarray
    event: np.ndarray
    keep: np.ndarray
    centers: dict
    dsid: np.ndarray
    lane: np.ndarray


def _lane_change_events(ds, frame_rate_hz: float, lookback_s: float, onset: float) -> LaneChangeEvents:
    """Every change of a sampled vehicle's lane id between two of its consecutive samples, with its
    crossing, onset and the vehicle's samples before it (see :func:`anticipation_report`)."""
    from cslstm import anticipation as an

    ix, traj = ds.index, ds.traj
    rows = ix.rows
    dsid, veh = traj[rows, 0].astype(np.int64), traj[rows, 1].astype(np.int64)
    frame, lane = traj[rows, 2].astype(np.int64), traj[rows, 5].astype(np.int64)
    lat, col = ix.lat, ix.col
    x = ds.xy[col, 0]
    keep = lat == 0
    centers = {}
    for key in set(zip(dsid[keep].tolist(), lane[keep].tolist(), strict=True)):
        m = keep & (dsid == key[0]) & (lane == key[1])
        centers[key] = float(np.median(x[m]))
    order = np.lexsort((frame, veh, dsid))
    lookback = int(round(lookback_s * frame_rate_hz))
    ev_samples, ev_t, ev_id = [], [], []
    t_c, t_0, cls, lines, sides = [], [], [], [], []
    prev_cross = {}
    for a, b in zip(order[:-1], order[1:], strict=True):
        if dsid[a] != dsid[b] or veh[a] != veh[b] or lane[a] == lane[b]:
            continue
        c_from, c_to = centers.get((dsid[a], lane[a])), centers.get((dsid[a], lane[b]))
        if c_from is None or c_to is None or abs(int(lane[b]) - int(lane[a])) != 1 or lat[a] == 0:
            continue
        line, towards = 0.5 * (c_from + c_to), math.copysign(1.0, c_to - c_from)
        k = an.crossing_index(ds.xy[col[a] : col[b] + 1, 0], line, towards)
        cross = int(col[a] + (k if k >= 0 else col[b] - col[a]))
        cross_frame = int(frame[a] + cross - col[a])
        vkey = (int(dsid[a]), int(veh[a]))
        earliest = max(cross_frame - lookback, prev_cross.get(vkey, -(10**9)) + 1)
        prev_cross[vkey] = cross_frame
        mine = order[(dsid[order] == dsid[a]) & (veh[order] == veh[a])]
        mine = mine[(frame[mine] < cross_frame) & (frame[mine] >= earliest)]
        if not len(mine):
            continue
        first = mine[0]
        lo = max(cross - (cross_frame - earliest), int(col[first] - ix.hist_frames[first]))
        on = an.onset_index(ds.xy[lo : cross + 1, 0], c_from, towards, onset)
        e = len(t_c)
        t_c.append(cross_frame / frame_rate_hz)
        t_0.append((cross_frame - (cross - lo) + on) / frame_rate_hz)
        cls.append(int(lat[a]))
        lines.append(line)
        sides.append(towards)
        ev_samples.append(mine)
        ev_t.append(frame[mine] / frame_rate_hz)
        ev_id.append(np.full(len(mine), e))
    return LaneChangeEvents(
        t_c=np.array(t_c),
        t_0=np.array(t_0),
        cls=np.array(cls, dtype=np.int64),
        lines=np.array(lines),
        sides=np.array(sides),
        samples=np.concatenate(ev_samples) if ev_samples else np.zeros(0, np.int64),
        t=np.concatenate(ev_t) if ev_t else np.zeros(0),
        event=np.concatenate(ev_id) if ev_id else np.zeros(0, np.int64),
        keep=keep,
        centers=centers,
        dsid=dsid,
        lane=lane,
    )


def _keep_lines(keep_ids: np.ndarray, ev: LaneChangeEvents) -> tuple[np.ndarray, np.ndarray]:
    """The lane lines beside each lane-keeping sample (NaN: no lane there) and their directions."""
    kl = np.full((len(keep_ids), 2), np.nan)
    kt = np.ones((len(keep_ids), 2))
    for j, s in enumerate(keep_ids):
        c = ev.centers[(ev.dsid[s], ev.lane[s])]
        for side, dl in enumerate((-1, 1)):
            nb = ev.centers.get((ev.dsid[s], ev.lane[s] + dl))
            if nb is not None:
                kl[j, side], kt[j, side] = 0.5 * (c + nb), math.copysign(1.0, nb - c)
    return kl, kt


def _trigger_inputs(
    model, ds, ids: np.ndarray, n_fp: int, t_h: int, t_f: int, d_s: int, velocity_frames: int, batch_size: int
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The lateral head's probabilities of the samples ``ids`` and, per predictor, their predicted lateral
    path over the first ``n_fp`` frames (the CS-LSTM's most likely mean, frozen time's)."""
    prob, cs_lat, ft_lat = [], [], []
    for lo in range(0, len(ids), batch_size):
        b_ids = ids[lo : lo + batch_size]
        b = ds[b_ids]
        pred, lat_p, _ = model(b["hist"], b["nbrs"], b["nbr_batch"], b["nbr_cell"])
        hist, _, _ = ds.full_rate(b_ids, t_h, t_f)
        prob.append(lat_p.double().numpy())
        cs_lat.append(hist[:, -1:, 0] + pred[: n_fp // d_s, :, 0].double().numpy().T)
        ft_lat.append(frozen_time(hist, t_f, velocity_frames)[:, :n_fp, 0])
    prob = np.concatenate(prob) if prob else np.zeros((0, 3))
    return prob, {
        "cslstm": np.concatenate(cs_lat) if cs_lat else np.zeros((0, 1)),
        "frozen_time": np.concatenate(ft_lat) if ft_lat else np.zeros((0, 1)),
    }


def _trigger_summary(ev: LaneChangeEvents, ev_s: np.ndarray, k_s: np.ndarray, ttc: np.ndarray) -> dict:
    """One trigger's anticipation at the matched false-alarm rates, its ROC AUC by time to crossing and
    its anticipation-vs-false-alarm curve."""
    from cslstm import anticipation as an

    motion = ev.t_c - ev.t_0
    r: dict = {}
    for rate in FA_RATES:
        th = an.threshold_at_rate(k_s, rate)
        r[f"fa_{rate:g}"] = {
            "threshold": th,
            "false_alarm_rate": an.false_alarm_rate(k_s, th),
            **an.summarise(an.anticipation_s(ev.event, ev.t, ev_s, ev.t_c, th), motion),
        }
    r["auc"] = {
        f"{lo:g}-{hi:g}s": an.roc_auc(ev_s[(ttc > lo) & (ttc <= hi)], k_s) for lo, hi in an.TTC_BINS_S
    }
    curve_rates = np.geomspace(0.002, 0.5, 24)
    r["curve"] = {
        "false_alarm_rate": [float(v) for v in curve_rates],
        "achieved_false_alarm_rate": [
            an.false_alarm_rate(k_s, an.threshold_at_rate(k_s, q)) for q in curve_rates
        ],
        "median_s": [
            float(np.median(an.anticipation_s(ev.event, ev.t, ev_s, ev.t_c, an.threshold_at_rate(k_s, q))))
            if len(ev.t_c)
            else math.nan
            for q in curve_rates
        ],
    }
    return r


def anticipation_table(a: dict) -> str:
    """:func:`anticipation_report` as markdown."""
    lines = [
        f"anticipation of {a['n_lane_changes']} lane changes ({a['n_lane_changes_by_class']}), "
        f"{a['n_keep_samples']} lane-keeping samples; lateral motion shows "
        f"{a['lateral_motion_before_crossing_s_median']:.2f} s before the crossing (median)",
        "| trigger | false alarms | median s before crossing | mean s | announced | median s before onset "
        "| AUC 0-1 s | AUC 1-2 s | AUC 2-3 s |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for key in ("cslstm", "cslstm_footprint", "frozen_time"):
        r = a[key]
        auc = " | ".join(f"{v:.3f}" for v in r["auc"].values())
        for rate in FA_RATES:
            f = r[f"fa_{rate:g}"]
            lines.append(
                f"| {key} | {f['false_alarm_rate']:.3f} | {f['median_s']:.2f} | {f['mean_s']:.2f} | "
                f"{f['announced_share']:.2f} | {f['median_before_onset_s']:.2f} | {auc} |"
            )
    rec = ", ".join(f"{k} {v:.2f}" for k, v in a["lateral_recall_by_time_to_crossing"].items())
    lines.append(f"lateral maneuver recall by time to crossing: {rec}")
    return "\n".join(lines)
