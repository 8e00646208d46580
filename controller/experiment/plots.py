"""The paper's figures (Figs. 4-7: lateral position, velocity, acceleration and leader distance of the
ego against time, one line per policy) and a top-down picture of a lane change."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from datagen.road import Road

COLORS = {"sumo": "tab:gray", "frozen_time": "tab:blue", "cslstm": "tab:red"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def representative_episode(traces: pd.DataFrame) -> str:
    """The episode where the MPC policies change lanes most (ties: the first), as the paper shows one."""
    mpc = traces[traces["policy"] != "sumo"]
    if not len(mpc):
        return str(traces["episode"].iloc[0])
    per_policy = mpc.groupby(["episode", "policy"], sort=False)["lane"].apply(
        lambda s: int(np.count_nonzero(np.diff(s.to_numpy())))
    )
    return str(per_policy.groupby(level="episode", sort=False).sum().idxmax())


def paper_figures(traces: pd.DataFrame, out_dir: Path, road: Road, episode: str | None = None) -> list[Path]:
    """Figs. 4-7 of ``episode`` (default: :func:`representative_episode`), one PNG each in ``out_dir``."""
    plt = _plt()
    episode = episode or representative_episode(traces)
    ep = traces[traces["episode"] == episode]
    panels = [
        ("y", "lateral position y (m)", "fig4_lateral_position"),
        ("speed", "velocity (m/s)", "fig5_velocity"),
        ("accel", "acceleration (m/s$^2$)", "fig6_acceleration"),
        ("leader_gap", "leader distance (m)", "fig7_leader_distance"),
    ]
    paths = []
    for col, label, stem in panels:
        fig, ax = plt.subplots(figsize=(6.4, 2.6), dpi=100)
        for pol, d in ep.groupby("policy", sort=False):
            v = d[col].replace([np.inf, -np.inf], np.nan)
            ax.plot(d["t"], v, label=pol, color=COLORS.get(pol), lw=1.2)
        if col == "y":
            for yc in road.lane_center(np.arange(road.n_lanes)):
                ax.axhline(yc, color="k", lw=0.4, ls=":")
        ax.set_xlabel("t (s)")
        ax.set_ylabel(label)
        ax.set_title(f"{episode}", fontsize=9)
        ax.legend(fontsize=8, loc="best")
        fig.tight_layout()
        p = Path(out_dir) / f"{stem}.png"
        fig.savefig(p)
        plt.close(fig)
        paths.append(p)
    return paths


def top_down(
    traces: pd.DataFrame,
    out_dir: Path,
    road: Road,
    ego_size: tuple[float, float],
    policy: str = "cslstm",
    window_s: float = 8.0,
) -> Path | None:
    """The ego's footprint every 2 s through its first lane change, with its leader (outlined at the
    ego's size in its lane's center: the trace keeps only its gap), over the lanes."""
    plt = _plt()
    length, width = ego_size
    tr = traces[traces["policy"] == policy]
    if not len(tr):
        tr = traces[traces["policy"] != "sumo"]
    if not len(tr):
        return None
    changes = ((ep, d, np.flatnonzero(np.diff(d["lane"].to_numpy()))) for ep, d in tr.groupby("episode"))
    first = next((c for c in changes if len(c[2])), None)  # the first episode with a lane change
    if first is None:
        return None
    episode, d, idx = first
    t_c = d["t"].iloc[idx[0]]
    w = d[(d["t"] >= t_c - window_s / 2) & (d["t"] <= t_c + window_s / 2)]
    fig, ax = plt.subplots(figsize=(9, 2.4), dpi=100)
    edges = road.y_min + np.r_[0.0, np.cumsum(road.lane_widths)]
    for k, y0 in enumerate(edges):
        outer = k in (0, road.n_lanes)
        ax.axhline(y0, color="k", lw=0.8 if outer else 0.5, ls="-" if outer else "--")
    # The ego (filled) and its leader (outlined, same colour) every 2 s, coloured by time.
    cmap = plt.get_cmap("viridis")
    snaps = w.iloc[::20]
    right = float(w["x"].max())
    for i, (_, r) in enumerate(snaps.iterrows()):
        c = cmap(i / max(len(snaps) - 1, 1))
        ax.add_patch(
            plt.Rectangle((r["x"] - length, r["y"] - width / 2), length, width, fc=c, alpha=0.7, ec=c)
        )
        ax.annotate(
            f"{r['t'] - t_c:+.0f} s",
            (r["x"] - length / 2, r["y"] - width / 2 - 0.3),
            fontsize=7,
            ha="center",
            va="top",
            color=c,
        )
        if np.isfinite(r["leader_gap"]):
            lx = r["x"] + r["leader_gap"]
            ly = float(road.lane_center(road.lane_of(r["y"])))
            ax.add_patch(plt.Rectangle((lx, ly - width / 2), length, width, fc="none", ec=c, lw=1.2))
            right = max(right, lx + length)
    ax.plot(w["x"] - length / 2, w["y"], color="k", lw=0.6)
    ax.set_xlim(float(w["x"].min()) - 2 * length, right + length)
    ax.set_ylim(road.y_min - 0.3 * road.lane_width, road.y_max + 0.3 * road.lane_width)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(
        f"{episode} {d['policy'].iloc[0]}: lane change at t = {t_c:.1f} s "
        "(ego filled, its leader outlined, every 2 s)",
        fontsize=9,
    )
    fig.tight_layout()
    p = Path(out_dir) / "lane_change_top_down.png"
    fig.savefig(p)
    plt.close(fig)
    return p
