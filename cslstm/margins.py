"""Equal-risk margins: per horizon step, how far a predictor's path must be moved so that the real
vehicle comes closer than it with a given one-sided probability, the ``risk``.

Three tails, each the distance (m) by which the real vehicle passes its prediction towards the ego
(``err = truth - prediction``, ``[lateral, longitudinal]``; :func:`passing`):

- ``lat``: ``|err_lat|``, the real footprint reaching beyond the footprint widened by the margin on
  either side;
- ``leader``: ``-err_lon``, a leader's real rear bumper behind the envelope's (moved back by the margin);
- ``follower``: ``err_lon``, a follower's real front bumper ahead of the envelope's (moved forward).

A margin meets the risk where the share of the samples passing it (:func:`exceedance`) is the risk:
the ``(1 - risk)`` quantile of the tail's distance (:func:`quantiles`). The CS-LSTM's margin is its own
sigma of the most likely mode scaled per step and tail by the ``(1 - risk)`` quantile of
``distance / sigma``; frozen time's is that quantile in metres per bin of what its history shows now
(:func:`cslstm.baselines.observed_motion`: the lateral tail binned by ``|v_lat|``, the longitudinal ones by
``|a_lon|``), so a lane-keeping vehicle gets the lateral margin lane-keeping vehicles need.
:func:`sample_errors` measures what both are fitted on (``cslstm/calibrate.py``, the validation split) and
checked on (``cslstm/evaluate.py``, the test split); :func:`stored_margins` reads one risk's margins back
from the sidecar for the closed loop (layout: :mod:`cslstm.calibrate`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import torch

from cslstm.baselines import frozen_time, observed_motion

log = logging.getLogger("cslstm.margins")

TAILS = ("lat", "leader", "follower")
"""The margins' tails, in the column order of :func:`passing` and :meth:`RiskMargins.at`."""
OBSERVED = {"lat": 0, "leader": 1, "follower": 1}
"""Which column of :func:`cslstm.baselines.observed_motion` bins each tail (0: |v_lat|, 1: |a_lon|)."""
UNITS = {"cslstm": "sigma", "frozen_time": "m"}
"""What each predictor's stored margins are in: multiples of its own sigma, or metres."""
CALIBRATE = "python cslstm/calibrate.py checkpoint=..."
"""The command that stores the margins (named in every refusal)."""


@dataclass
class SampleErrors:
    """Per sample and model output point (frames ``d_s, 2 d_s, ..., t_f``), in metres: the CS-LSTM's most
    likely mode's error ``cs_err (n, P, 2)`` (``truth - mean``, ``[lateral, longitudinal]``) and sigma
    ``cs_sigma (n, P, 2)``, frozen time's error ``ft_err (n, P, 2)``, ``mask (n, P)`` where the truth is
    recorded, and ``motion (n, 2)`` what each history shows now (:func:`observed_motion`)."""

    frames: list[int]
    cs_err: np.ndarray
    cs_sigma: np.ndarray
    ft_err: np.ndarray
    mask: np.ndarray
    motion: np.ndarray


@torch.no_grad()
def sample_errors(
    model,
    ds,
    *,
    frame_rate_hz: float,
    t_h: int,
    t_f: int,
    d_s: int,
    length_to_m: float,
    velocity_frames: int,
    accel_frames: int,
    batch_size: int,
) -> SampleErrors:
    """:class:`SampleErrors` of ``model`` (its ``forward``: the most likely mode) and of frozen time on
    every sample of ``ds`` (a :class:`cslstm.data.TrajectoryBatches`)."""
    frames = list(range(d_s, t_f + 1, d_s))
    at = np.asarray(frames) - 1
    cs_err, cs_sig, ft_err, mask, motion = [], [], [], [], []
    for lo in range(0, len(ds), batch_size):
        ids = np.arange(lo, min(lo + batch_size, len(ds)))
        b = ds[ids]
        fut, _, _ = model(b["hist"], b["nbrs"], b["nbr_batch"], b["nbr_cell"])  # (P, B, 5) relative
        out = fut.double().numpy().transpose(1, 0, 2)
        cs_err.append(b["fut"].double().numpy().transpose(1, 0, 2) - out[..., 0:2])
        cs_sig.append(out[..., 2:4])
        hist, truth, m = ds.full_rate(ids, t_h, t_f)
        ft_err.append((truth - frozen_time(hist, t_f, velocity_frames))[:, at])
        mask.append(m[:, at] > 0)
        seen = hist.copy()  # as the loop's perception: NaN before the sample's first history frame
        seen[np.arange(-t_h, 1)[None, :] < -ds.index.hist_frames[ids][:, None]] = np.nan
        motion.append(
            observed_motion(
                seen,
                frame_rate_hz,
                velocity_frames=velocity_frames,
                accel_frames=accel_frames,
                length_to_m=length_to_m,
            )
        )
    if not cs_err:
        raise ValueError("no samples to calibrate the margins on")
    cat = np.concatenate
    return SampleErrors(
        frames,
        cat(cs_err) * length_to_m,
        cat(cs_sig) * length_to_m,
        cat(ft_err) * length_to_m,
        cat(mask),
        cat(motion),
    )


def passing(err: np.ndarray) -> np.ndarray:
    """``(..., 3)`` distance (m) by which the real vehicle passes its prediction per tail (:data:`TAILS`)
    from ``err (..., 2)`` = truth - prediction ``[lateral, longitudinal]``."""
    return np.stack([np.abs(err[..., 0]), -err[..., 1], err[..., 1]], axis=-1)


def scores(errors: SampleErrors, predictor: str) -> np.ndarray:
    """``(n, P, 3)``: what the margins of ``predictor`` are quantiles of, per tail: the CS-LSTM's
    distance in units of its sigma (the lateral tail by its lateral sigma, the others by the
    longitudinal one), frozen time's in metres."""
    if predictor == "cslstm":
        sig = errors.cs_sigma[..., [0, 1, 1]]
        return passing(errors.cs_err) / np.maximum(sig, np.finfo(float).tiny)
    return passing(errors.ft_err)


def bin_of(motion: np.ndarray, edges: dict[str, list[float]]) -> np.ndarray:
    """``(n, 3)`` bin index per sample and tail: ``motion`` (:func:`observed_motion`) against each tail's
    ``edges`` (increasing; a value at an edge falls in the upper bin; no edges: one bin)."""
    return np.stack([np.digitize(motion[:, OBSERVED[t]], edges.get(t, [])) for t in TAILS], axis=1)


def quantiles(
    score: np.ndarray,
    mask: np.ndarray,
    bins: np.ndarray,
    n_bins: int,
    risks: list[float],
    min_samples: int,
) -> tuple[np.ndarray, list[int]]:
    """``(R, B, P)`` margin per risk, bin and point: the ``(1 - risk)`` quantile of ``score (n, P)``
    over the recorded samples (``mask``) of each bin (``bins (n,)``), at least 0, and the samples per bin.
    A bin with fewer than ``min_samples`` recorded samples at a point takes the largest margin of the
    bins with enough there (the cautious choice; logged)."""
    q = np.full((len(risks), n_bins, score.shape[1]), np.nan)
    counts = [int(np.sum(bins == b)) for b in range(n_bins)]
    enough = np.zeros((n_bins, score.shape[1]), dtype=bool)
    levels = 1.0 - np.asarray(risks, dtype=float)
    for b in range(n_bins):
        for p in range(score.shape[1]):
            s = score[(bins == b) & mask[:, p], p]
            if len(s) >= max(1, min_samples):
                q[:, b, p] = np.maximum(np.quantile(s, levels), 0.0)
                enough[b, p] = True
    if not enough.any(axis=0).all():
        p = int(np.flatnonzero(~enough.any(axis=0))[0])
        raise ValueError(
            f"fewer than {min_samples} recorded samples in every bin at horizon point {p + 1} of "
            f"{score.shape[1]}: calibrate on a larger split, or lower margins.min_samples"
        )
    for b, p in zip(*np.nonzero(~enough), strict=True):
        q[:, b, p] = np.nanmax(q[:, enough[:, p], p], axis=1)
    if (~enough).any():
        log.info(
            "%d bin-points had fewer than %d samples: the largest bin's margin there",
            (~enough).sum(),
            min_samples,
        )
    return q, counts


def fit(
    errors: SampleErrors, predictor: str, risks: list[float], edges: dict[str, list[float]], min_samples: int
) -> dict:
    """The sidecar entry of ``predictor``'s margins (:mod:`cslstm.calibrate`): per tail its bin edges,
    samples per bin and ``[risk][bin][point]`` margins."""
    s = scores(errors, predictor)
    bins = bin_of(errors.motion, edges)
    out: dict = {"unit": UNITS[predictor], "edges": {}, "counts": {}}
    for j, tail in enumerate(TAILS):
        e = [float(v) for v in edges.get(tail, [])]
        q, counts = quantiles(s[..., j], errors.mask, bins[:, j], len(e) + 1, risks, min_samples)
        out["edges"][tail], out["counts"][tail], out[tail] = e, counts, q.tolist()
    return out


def exceedance(errors: SampleErrors, predictor: str, entry: dict, risk_index: int) -> dict[str, list[float]]:
    """Per tail and output point: the share of the recorded samples whose real vehicle passes the
    margin of ``entry`` (a :func:`fit` result) at ``risks[risk_index]``."""
    s = scores(errors, predictor)
    bins = bin_of(errors.motion, entry["edges"])
    out = {}
    for j, tail in enumerate(TAILS):
        table = np.asarray(entry[tail], dtype=float)[risk_index]  # (B, P)
        m = table[bins[:, j]]  # (n, P)
        over = (s[..., j] > m) & errors.mask
        out[tail] = (over.sum(0) / np.maximum(errors.mask.sum(0), 1)).tolist()
    return out


@dataclass(frozen=True)
class RiskMargins:
    """One predictor's margins at one ``risk``, at frames 1..T: per tail (:data:`TAILS`) the bin edges
    of what binds it (:data:`OBSERVED`) and ``table (B, T)``; ``unit`` ``sigma`` (multiples of the
    predictor's own sigma) or ``m``; ``accel_frames``, ``velocity_frames``: how the binning's
    :func:`observed_motion` was computed."""

    risk: float
    unit: str
    edges: dict[str, np.ndarray]
    table: dict[str, np.ndarray]
    accel_frames: int
    velocity_frames: int

    def at(self, motion: np.ndarray | None) -> np.ndarray:
        """``(n, T, 3)`` margins of ``n`` targets whose histories show ``motion (n, 2)`` (None: one bin
        per tail, ``n = 1``)."""
        if motion is None:
            if any(len(e) for e in self.edges.values()):
                raise ValueError("these margins are binned by observed motion: pass each target's")
            return np.stack([self.table[t][0] for t in TAILS], axis=-1)[None]
        cols = [self.table[t][np.digitize(motion[:, OBSERVED[t]], self.edges[t])] for t in TAILS]
        return np.stack(cols, axis=-1)


def stored_margins(sidecar: dict, predictor: str, risk: float, horizon: int) -> RiskMargins:
    """``predictor``'s margins at ``risk`` from the sidecar's ``calibration.risk``, at frames 1..horizon
    (linear between the stored points; metres from 0 at now, sigma scales held before the first point);
    a one-line ``ValueError`` naming the command where the sidecar lacks them or that risk."""
    cal = (sidecar.get("calibration") or {}).get("risk")
    if not cal or predictor not in cal:
        raise ValueError(
            f"the checkpoint's sidecar holds no equal-risk margins of {predictor}: store them with {CALIBRATE}"
        )
    levels = [float(r) for r in cal["levels"]]
    i = next((j for j, r in enumerate(levels) if math.isclose(r, float(risk), rel_tol=1e-9)), None)
    if i is None:
        raise ValueError(
            f"prediction.risk={risk} is not a risk the sidecar is calibrated for ({levels}): choose one of "
            f"them, or add it with {CALIBRATE} 'risks=[...]'"
        )
    frames = np.asarray(cal["frames"], dtype=float)
    if frames[-1] < horizon:
        raise ValueError(
            f"the sidecar's margins reach {int(frames[-1])} frames, the horizon is {horizon}: "
            f"recalibrate with {CALIBRATE}"
        )
    entry = cal[predictor]
    k = np.arange(1, horizon + 1, dtype=float)
    table = {}
    for tail in TAILS:
        rows = np.asarray(entry[tail], dtype=float)[i]  # (B, P)
        if entry["unit"] == "m":
            table[tail] = np.stack([np.interp(k, np.r_[0.0, frames], np.r_[0.0, r]) for r in rows])
        else:
            table[tail] = np.stack([np.interp(k, frames, r) for r in rows])
    obs = cal["observed"]
    return RiskMargins(
        float(levels[i]),
        str(entry["unit"]),
        {t: np.asarray(entry["edges"][t], dtype=float) for t in TAILS},
        table,
        int(obs["accel_frames"]),
        int(obs["velocity_frames"]),
    )


def risk_problem(cal) -> str | None:
    """Where a sidecar's ``calibration.risk`` is not usable as margins, in one phrase; None: nowhere."""
    if not cal:
        return None
    levels, frames = cal.get("levels"), cal.get("frames")
    if (
        not isinstance(levels, list)
        or not levels
        or not all(isinstance(r, float | int) and 0 < r < 1 for r in levels)
    ):
        return f"calibration.risk.levels is {levels!r}, not risks in (0, 1)"
    if not isinstance(frames, list) or not frames:
        return f"calibration.risk.frames is {frames!r}, not a list of frames"
    for name in UNITS:
        entry = cal.get(name)
        if entry is None:
            continue
        for tail in TAILS:
            n_bins = len(entry.get("edges", {}).get(tail, [])) + 1
            a = np.asarray(entry.get(tail), dtype=object)
            if a.shape != (len(levels), n_bins, len(frames)):
                shape = f"{len(levels)} x {n_bins} x {len(frames)}"
                return f"calibration.risk.{name}.{tail} is not [risk][bin][frame] of {shape}"
            v = a.astype(float)
            if not np.all(np.isfinite(v)) or np.any(v < 0):
                return f"calibration.risk.{name}.{tail} holds values that are not finite margins >= 0"
    return None


def risk_report(errors: SampleErrors, cal: dict, risk: float, horizons_s, frame_rate_hz: float) -> dict:
    """On the samples of ``errors`` (the test split): per predictor, at ``risk`` (one of the sidecar's
    ``calibration.risk`` ``cal``) and the horizons, the one-sided exceedance of each tail (``lon_leader``:
    the real rear behind the leader envelope's; ``lon_follower``: the real front ahead of the follower
    envelope's; ``lat``: the real footprint beyond the widened one) and the coverage (``lon``: between
    both; ``lat``), fractions; ``reliability``: the exceedance of every tail at every stored risk."""
    levels = [float(r) for r in cal["levels"]]
    i = next((j for j, r in enumerate(levels) if math.isclose(r, float(risk), rel_tol=1e-9)), None)
    if i is None:
        raise ValueError(
            f"risk={risk} is not one the sidecar is calibrated for ({levels}): add it with {CALIBRATE}"
        )
    at = [errors.frames.index(int(round(h * frame_rate_hz))) for h in horizons_s]
    keys = {"lat": "lat", "leader": "lon_leader", "follower": "lon_follower"}
    exc, cov, rel = {}, {}, {"levels": levels, "horizons_s": list(horizons_s)}
    for p in UNITS:
        per = [exceedance(errors, p, cal[p], j) for j in range(len(levels))]
        exc[p] = {keys[t]: [per[i][t][k] for k in at] for t in TAILS}
        cov[p] = {
            "lon": [1.0 - a - b for a, b in zip(exc[p]["lon_leader"], exc[p]["lon_follower"], strict=True)],
            "lat": [1.0 - a for a in exc[p]["lat"]],
        }
        rel[p] = {keys[t]: [[e[t][k] for k in at] for e in per] for t in TAILS}
    return {"risk": levels[i], "exceedance": exc, "coverage": cov, "reliability": rel}


def risk_table(report: dict) -> str:
    """:func:`risk_report` as markdown: exceedance (%) per predictor, tail and horizon."""
    hs = report["reliability"]["horizons_s"]
    lines = [
        f"one-sided exceedance of the equal-risk margins at risk {100 * report['risk']:g} % (test split, %)",
        "| predictor | tail | " + " | ".join(f"{h} s" for h in hs) + " |",
        "|---|---|" + "---:|" * len(hs),
    ]
    for p, tails in report["exceedance"].items():
        for tail, v in tails.items():
            lines.append(f"| {p} | {tail} | " + " | ".join(f"{100 * x:.1f}" for x in v) + " |")
    return "\n".join(lines)
