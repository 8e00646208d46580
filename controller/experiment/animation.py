"""An animation of each ego lane change (docs/evaluation.md, The lane-change animation): the top-down view
around the ego from a few seconds before to a few after, with its neighbours, the forecasts the controller
used, its NMPC plan, the chosen lane and the lanes' costs J, from the clips the episode recorded
(:mod:`controller.loop.clips`).

The view moves with the ego (x relative to the ego's front bumper; y is stretched against x so that the
lanes show). Written with matplotlib's animation writers: a GIF through Pillow, or an MP4 through
ffmpeg where it is installed (``format: auto``); one frame every ``frame_stride`` steps, played at real
time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.experiment.plots import _plt
from controller.loop.clips import COST_OFFSETS, Clips, Frame, clips_path, cost_text, load_clips
from controller.loop.episode import SUMO_POLICY
from datagen.road import Road

EGO_COLOR = "tab:red"
PREDICTED_COLOR = "tab:blue"
"""Predicted vehicles that are not leaders (the neighbour lanes' followers) and their forecasts."""
LEADER_COLOR = "tab:orange"
"""The leaders in the left, own and right lane and their forecasts."""
OTHER_COLOR = "0.6"
PLAN_COLOR = "tab:green"
LANE_COLOR = (0.17, 0.63, 0.17, 0.22)
"""The chosen (target) lane's shading."""


@dataclass(frozen=True)
class AnimationParams:
    """conf/evaluate.yaml ``animation``."""

    policy: str  # whose lane changes (else the first MPC policy of the episode)
    behind_m: float  # m of road shown behind the ego's front bumper
    ahead_m: float  # m shown ahead of it
    frame_stride: int  # one frame every this many 0.1 s steps
    format: str  # auto (mp4 where ffmpeg is installed, else gif) | gif | mp4
    width_in: float  # figure size (inches) and resolution
    height_in: float
    dpi: int
    figures_lane_changes: int  # lane changes in the copy in figures_dir (shown in the README and docs)

    def __post_init__(self) -> None:
        if not (self.behind_m >= 0 and self.ahead_m > 0 and self.width_in > 0 and self.height_in > 0):
            raise ValueError(
                f"animation: need behind_m >= 0 and ahead_m, width_in, height_in > 0, got {self}"
            )
        if int(self.frame_stride) < 1 or int(self.dpi) < 1 or int(self.figures_lane_changes) < 0:
            raise ValueError(
                "animation: need frame_stride >= 1, dpi >= 1 and figures_lane_changes >= 0, got "
                f"{self.frame_stride}, {self.dpi}, {self.figures_lane_changes}"
            )
        if animation_format(self.format) == "mp4" and not _ffmpeg():
            raise ValueError(
                "animation.format=mp4 needs ffmpeg, which matplotlib does not find: use gif or auto"
            )


def _ffmpeg() -> bool:
    from matplotlib import animation

    return animation.writers.is_available("ffmpeg")


def animation_format(fmt: str) -> str:
    """``gif`` or ``mp4`` for ``fmt`` (``auto``: mp4 where matplotlib finds ffmpeg)."""
    if fmt not in ("auto", "gif", "mp4"):
        raise ValueError(f"animation.format must be auto, gif or mp4, got '{fmt}'")
    if fmt != "auto":
        return fmt
    return "mp4" if _ffmpeg() else "gif"


def frame_plan(
    clips: Clips, stride: int, max_clips: int | None = None
) -> list[tuple[int, Frame, tuple[int, np.ndarray] | None]]:
    """What is drawn: every ``stride``-th frame of the first ``max_clips`` clips as ``(clip, frame,
    decision)``, ``decision`` the clip's last decision up to that frame (also one between the drawn
    frames; None before the clip's first): the lane it was taken in and its lane costs J (COST_OFFSETS
    from that lane)."""
    n = len(clips) if max_clips is None else min(len(clips), int(max_clips))
    plan = []
    for c in range(n):
        decision = None
        for i, f in enumerate(clips.frames(c)):
            if np.any(np.isfinite(f.costs)):  # a decision was taken at this step
                decision = (f.lane, f.costs)
            if i % stride == 0:
                plan.append((c, f, decision))
    return plan


def lane_change_animation(
    clips: Clips,
    path: str | Path,
    road: Road,
    ego_size: tuple[float, float],
    params: AnimationParams,
    title: str,
    max_clips: int | None = None,
) -> Path | None:
    """Write the animation of ``clips`` (the first ``max_clips``) to ``path`` (``.gif`` or ``.mp4``);
    None when there is no lane change."""
    path = Path(path)
    plan = frame_plan(clips, params.frame_stride, max_clips)
    if not plan:
        return None
    plt = _plt()
    from matplotlib import animation
    from matplotlib.layout_engine import TightLayoutEngine
    from matplotlib.patches import Polygon, Rectangle

    dt = float(np.median(np.diff(clips.a["t"]))) if len(clips.a["t"]) > 1 else 0.1
    fps = 1.0 / (dt * params.frame_stride)
    if path.suffix == ".mp4":
        writer = animation.FFMpegWriter(fps=fps)
    else:
        writer = animation.PillowWriter(fps=fps)
    length, width = ego_size
    fig, ax = plt.subplots(figsize=(params.width_in, params.height_in), dpi=params.dpi)
    edges = road.y_min + road.lane_width * np.arange(road.n_lanes + 1)
    for k, y0 in enumerate(edges):
        outer = k in (0, road.n_lanes)
        ax.axhline(y0, color="k" if outer else "0.75", lw=1.0 if outer else 0.6)
    ax.set_xlim(-params.behind_m, params.ahead_m)
    ax.set_ylim(road.y_min - 0.15 * road.lane_width, road.y_max + 0.15 * road.lane_width)
    ax.set_xlabel(
        "m ahead of the ego's front bumper\nred: the ego, green: its NMPC plan; orange: its leaders, blue: "
        "the followers it predicts, lines: the forecasts it used; shaded: the chosen lane",
        fontsize=7,
    )
    ax.set_yticks(road.lane_center(np.arange(road.n_lanes)))
    ax.set_yticklabels([f"lane {i}" for i in range(road.n_lanes)], fontsize=7)
    ax.tick_params(axis="x", labelsize=7)
    head = ax.set_title("lane change 0/0 (lane 0 -> 1 at 0.0 s): +0.0 s, 0.0 m/s", fontsize=8)
    # Laid out once around a title of the length drawn (Figure.tight_layout would leave a layout engine
    # that makes every savefig, i.e. every frame, draw the figure twice).
    TightLayoutEngine().execute(fig)
    # What does not move (the axes, ticks, labels, lane lines) is drawn once and becomes the figure's
    # background image, so that each frame (a whole savefig for the writers) draws only what moves.
    head.set_text("")
    fig.canvas.draw()
    fig.figimage(np.asarray(fig.canvas.buffer_rgba()).copy(), zorder=-10)
    for line in ax.lines:
        line.set_visible(False)
    ax.axis("off")
    ax.patch.set_visible(False)
    band = ax.add_patch(
        Rectangle(
            (-params.behind_m, 0), params.behind_m + params.ahead_m, road.lane_width, fc=LANE_COLOR, lw=0
        )
    )
    x_lo, x_hi = -params.behind_m - 2 * length, params.ahead_m + 2 * length  # the neighbours drawn
    n_nb = max(len(f.neighbours) for _, f, _ in plan)
    n_fc = max(len(f.forecast_ids) for _, f, _ in plan)
    cars = [ax.add_patch(Rectangle((0, 0), 1, 1, lw=0.5, ec="k", visible=False)) for _ in range(n_nb)]
    lines = [ax.plot([], [], lw=1.2, marker=".", ms=2.5)[0] for _ in range(n_fc)]
    (plan_line,) = ax.plot([], [], color=PLAN_COLOR, lw=1.6)
    ego = ax.add_patch(Polygon(np.zeros((4, 2)), closed=True, fc=EGO_COLOR, ec="k", lw=0.6))
    costs_txt = {
        off: ax.text(params.ahead_m * 0.98, 0, "", ha="right", va="center", fontsize=7)
        for off in COST_OFFSETS
    }
    corners = np.array([[-length, -width / 2], [0, -width / 2], [0, width / 2], [-length, width / 2]])
    with writer.saving(fig, str(path), params.dpi):
        for c, f, decision in plan:
            ex, ey, yaw = float(f.ego[0]), float(f.ego[1]), float(f.ego[2])
            band.set_y(float(road.lane_center(f.target_lane)) - road.lane_width / 2)
            rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
            ego.set_xy(corners @ rot.T + [0.0, ey])
            leaders = set(int(v) for v in f.leaders if v >= 0)
            predicted = set(int(v) for v in f.forecast_ids)
            rel = f.neighbours[:, 1] - ex
            shown = f.neighbours[(rel > x_lo) & (rel < x_hi)]
            for patch, row in zip(cars, shown, strict=False):
                vid, x, y, ln, wd = (float(v) for v in row)
                kind = (
                    LEADER_COLOR if vid in leaders else PREDICTED_COLOR if vid in predicted else OTHER_COLOR
                )
                patch.set(xy=(x - ln - ex, y - wd / 2), width=ln, height=wd, fc=kind, visible=True)
            for patch in cars[len(shown) :]:
                patch.set_visible(False)
            now = {int(row[0]): row[1:3] for row in f.neighbours}
            for line, vid, fc in zip(lines, f.forecast_ids, f.forecasts, strict=False):
                pts = np.vstack([now[int(vid)], fc]) if int(vid) in now else fc  # from where it is now
                line.set_data(pts[:, 0] - ex, pts[:, 1])
                line.set_color(LEADER_COLOR if int(vid) in leaders else PREDICTED_COLOR)
                line.set_visible(True)
            for line in lines[len(f.forecast_ids) :]:
                line.set_visible(False)
            plan_line.set_data(f.plan[:, 0] - ex, f.plan[:, 1])
            for i, off in enumerate(COST_OFFSETS):
                lane = decision[0] + off if decision is not None else -1
                txt = costs_txt[off]
                if not road.has_lane(lane):
                    txt.set_text("")
                    continue
                costs = decision[1]
                chosen = lane == f.target_lane
                txt.set_text(("chosen  " if chosen else "") + f"J = {cost_text(float(costs[i]))}")
                txt.set_y(float(road.lane_center(lane)))
                txt.set_fontweight("bold" if chosen else "normal")
            changes = clips.changes(c)
            t0, a, b = changes[0]
            head.set_text(
                f"{title}: lane change {c + 1}/{len(clips)} (lane {int(a)} -> {int(b)} at {t0:.1f} s): "
                f"{f.t - t0:+.1f} s, {float(f.ego[3]):.1f} m/s"
            )
            writer.grab_frame()
    plt.close(fig)
    return path


def animate_episode(
    out_dir: str | Path,
    episode: str,
    road: Road,
    ego_size: tuple[float, float],
    params: AnimationParams,
    dest: str | Path | None = None,
    max_clips: int | None = None,
) -> Path | None:
    """The animation of ``episode``'s lane changes under ``params.policy`` (else its first MPC policy)
    from ``out_dir/clips/<episode>.npz``, written to ``dest`` (default ``out_dir/lane_changes.gif`` or
    ``.mp4``); None when the episode recorded no lane change."""
    path = clips_path(out_dir, episode)
    if not path.exists():
        return None
    per_policy = load_clips(path)
    mpc = [p for p in per_policy if p != SUMO_POLICY]
    policy = params.policy if params.policy in per_policy else (mpc or list(per_policy) or [None])[0]
    if policy is None:
        return None
    dest = Path(dest) if dest else Path(out_dir) / f"lane_changes.{animation_format(params.format)}"
    return lane_change_animation(
        per_policy[policy], dest, road, ego_size, params, f"{episode} {policy}", max_clips
    )
