"""The scenes around each ego lane change, kept during an episode for the evaluation's animation
(:mod:`controller.experiment.animation`; docs/evaluation.md, The lane-change animation).

:class:`ClipRecorder` is an episode hook (:mod:`controller.loop.hooks`). Every step it makes a compact
frame (the ego, the vehicles around it, the forecasts the controller used, its NMPC plan, the chosen lane
and the lanes' costs J) and holds the last ``before_s`` seconds of them in a ring buffer; when the ego's
lane changes, those frames and the next ``after_s`` seconds become a clip (a change within a clip's
window extends it). Only clips are kept, so the memory is bounded by the lane changes, not the episode.
:meth:`ClipRecorder.arrays` packs them into flat arrays (``numpy.savez``); :class:`Clips` reads them back.
Positions are SUMO's ``(x, y)``: longitudinal, lateral, of the front bumper (m).
"""

from __future__ import annotations

import io
import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controller.loop.hooks import EpisodeHook, StepView
from controller.mpc.vehicle import State
from datagen.road import LEFT

CLIPS_DIR = "clips"
"""Where the evaluation keeps them: ``out_dir/clips/<episode>.npz``."""
COST_OFFSETS = (-LEFT, 0, LEFT)
"""Order of the lane costs in a frame: right, keep, left (the trace's J_right, J_keep, J_left)."""
EGO_COLUMNS = ("x", "y", "yaw", "speed")
NEIGHBOUR_COLUMNS = ("vid", "x", "y", "length", "width")


def cost_text(j: float) -> str:
    """A lane's cost J as written beside it: ``infeasible`` where its LP has no solution (J = inf)."""
    if math.isnan(j):
        return "-"
    return f"{j:.3f}" if math.isfinite(j) else "infeasible"


@dataclass(frozen=True)
class ClipParams:
    """conf/evaluate.yaml ``clips``."""

    before_s: float  # s kept before the step the ego's lane changes
    after_s: float  # s kept after it
    forecast_stride: int  # frames between the kept points of each forecast and of the plan

    def __post_init__(self) -> None:
        if not (self.before_s >= 0 and self.after_s >= 0) or int(self.forecast_stride) < 1:
            raise ValueError(
                f"clips: need before_s >= 0, after_s >= 0 and forecast_stride >= 1 (frames), got {self}"
            )


@dataclass
class Frame:
    """One recorded step of a clip."""

    t: float  # s since the policy took over
    ego: np.ndarray  # (4,) EGO_COLUMNS
    lane: int
    target_lane: int
    costs: np.ndarray  # (3,) the lane costs J in COST_OFFSETS' order, NaN where no decision was taken
    leaders: np.ndarray  # (3,) perception ids of the leaders in COST_OFFSETS' lanes, -1 where none
    neighbours: np.ndarray  # (n, 5) NEIGHBOUR_COLUMNS
    forecast_ids: np.ndarray  # (m,) perception ids of the predicted vehicles
    forecasts: np.ndarray  # (m, Q, 2) their forecasts (the controller's), every forecast_stride-th point
    plan: np.ndarray  # (P, 2) the ego's NMPC plan, every forecast_stride-th row, NaN when none


@dataclass
class _Clip:
    frames: list[Frame] = field(default_factory=list)
    changes: list[tuple[float, int, int]] = field(default_factory=list)  # (t, from lane, to lane)


class ClipRecorder(EpisodeHook):
    """Keeps the frames within ``before_s`` / ``after_s`` of each ego lane change (an episode hook)."""

    def __init__(self, params: ClipParams, dt: float, horizon: int) -> None:
        self.params = params
        self.dt = dt
        self.before = int(round(params.before_s / dt))
        self.after = int(round(params.after_s / dt))
        s = int(params.forecast_stride)
        self._fc_idx = np.arange(s - 1, horizon, s)  # forecast frames 1..horizon: every s-th, the last one in
        self._plan_idx = np.arange(0, horizon + 1, s)  # plan rows 0..T
        self._buffer: deque[Frame] = deque(maxlen=self.before)
        self.clips: list[_Clip] = []
        self._until = -1  # the last step of the open clip
        self._prev_lane: int | None = None

    def step(self, env, view: StepView) -> None:
        frame = self._frame(view)
        if self._prev_lane is not None and view.lane != self._prev_lane:
            if view.k > self._until:  # a new clip, opened by the frames before the change
                self.clips.append(_Clip(frames=list(self._buffer)))
                self._buffer.clear()
            self.clips[-1].changes.append((view.t, self._prev_lane, view.lane))
            self._until = view.k + self.after
        if view.k <= self._until:
            self.clips[-1].frames.append(frame)
        else:
            self._buffer.append(frame)
        self._prev_lane = view.lane

    def _frame(self, view: StepView) -> Frame:
        o = view.obs
        nb = np.column_stack(
            [[view.perception.vid(str(s)) for s in o.ids], o.lon, o.lat, o.length, view.widths]
        ).astype(np.float32)
        drv = view.driver
        leaders = np.array(
            [nb_.vid if (nb_ := view.nbrs.leaders.get(off)) is not None else -1 for off in COST_OFFSETS]
        )
        if drv is not None and drv.last_predictions:
            ids = np.array(sorted(drv.last_predictions), dtype=np.int64)
            fc = np.stack([drv.last_predictions[v][self._fc_idx][:, ::-1] for v in ids]).astype(np.float32)
        else:
            ids, fc = np.zeros(0, dtype=np.int64), np.zeros((0, len(self._fc_idx), 2), np.float32)
        plan = np.full((len(self._plan_idx), 2), np.nan, dtype=np.float32)
        res = drv.last_control if drv is not None else None
        if res is not None:
            plan[:] = res.trajectory[self._plan_idx][:, [State.x, State.y]]
        costs = np.array([view.info.costs.get(off, math.nan) for off in COST_OFFSETS], dtype=np.float32)
        return Frame(
            t=view.t,
            ego=np.array([view.x, view.y, view.yaw, view.speed], dtype=np.float32),
            lane=view.lane,
            target_lane=view.info.target_lane if drv is not None else view.lane,
            costs=costs,
            leaders=leaders,
            neighbours=nb.reshape(-1, len(NEIGHBOUR_COLUMNS)),
            forecast_ids=ids,
            forecasts=fc,
            plan=plan,
        )

    def arrays(self) -> dict[str, np.ndarray]:
        """The clips as flat arrays (:class:`Clips` reads them back)."""
        frames = [f for c in self.clips for f in c.frames]
        n_fc, n_plan = len(self._fc_idx), len(self._plan_idx)

        def ptr(counts):
            return np.r_[0, np.cumsum(counts)].astype(np.int64)

        return {
            "t": np.array([f.t for f in frames], dtype=np.float64),
            "clip": np.repeat(np.arange(len(self.clips)), [len(c.frames) for c in self.clips]),
            "ego": np.array([f.ego for f in frames], dtype=np.float32).reshape(-1, len(EGO_COLUMNS)),
            "lane": np.array([f.lane for f in frames], dtype=np.int64),
            "target_lane": np.array([f.target_lane for f in frames], dtype=np.int64),
            "costs": np.array([f.costs for f in frames], dtype=np.float32).reshape(-1, len(COST_OFFSETS)),
            "leaders": np.array([f.leaders for f in frames], dtype=np.int64).reshape(-1, len(COST_OFFSETS)),
            "nb_ptr": ptr([len(f.neighbours) for f in frames]),
            "nb": np.concatenate([f.neighbours for f in frames] or [np.zeros((0, 5), np.float32)]),
            "fc_ptr": ptr([len(f.forecast_ids) for f in frames]),
            "fc_id": np.concatenate([f.forecast_ids for f in frames] or [np.zeros(0, np.int64)]),
            "fc": np.concatenate([f.forecasts for f in frames] or [np.zeros((0, n_fc, 2), np.float32)]),
            "plan": np.array([f.plan for f in frames], dtype=np.float32).reshape(-1, n_plan, 2),
            "changes": np.array(
                [(i, t, a, b) for i, c in enumerate(self.clips) for (t, a, b) in c.changes], dtype=np.float64
            ).reshape(-1, 4),
        }


class Clips:
    """The clips of one policy's episode, from :meth:`ClipRecorder.arrays` (e.g. read from an ``.npz``)."""

    def __init__(self, arrays) -> None:
        self.a = {k: np.asarray(arrays[k]) for k in arrays}

    def __len__(self) -> int:
        return int(self.a["clip"].max()) + 1 if len(self.a["clip"]) else 0

    def changes(self, clip: int) -> np.ndarray:
        """``(n, 3)``: (t, from lane, to lane) of each lane change in ``clip``."""
        ch = self.a["changes"]
        return ch[ch[:, 0] == clip][:, 1:]

    def frames(self, clip: int) -> list[Frame]:
        a = self.a
        out = []
        for i in np.flatnonzero(a["clip"] == clip):
            nb = slice(a["nb_ptr"][i], a["nb_ptr"][i + 1])
            fc = slice(a["fc_ptr"][i], a["fc_ptr"][i + 1])
            out.append(
                Frame(
                    t=float(a["t"][i]),
                    ego=a["ego"][i],
                    lane=int(a["lane"][i]),
                    target_lane=int(a["target_lane"][i]),
                    costs=a["costs"][i],
                    leaders=a["leaders"][i],
                    neighbours=a["nb"][nb],
                    forecast_ids=a["fc_id"][fc],
                    forecasts=a["fc"][fc],
                    plan=a["plan"][i],
                )
            )
        return out


def clips_path(out_dir: str | Path, episode: str) -> Path:
    """Where the evaluation keeps an episode's clips: ``out_dir/clips/<episode>.npz``."""
    return Path(out_dir) / CLIPS_DIR / f"{episode}.npz"


def clips_npz(per_policy: dict[str, dict[str, np.ndarray]]) -> bytes:
    """One episode's clips, ``{policy: ClipRecorder.arrays()}``, as the bytes of a compressed ``.npz``."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **{f"{p}.{k}": v for p, arrays in per_policy.items() for k, v in arrays.items()})
    return buf.getvalue()


def load_clips(path: str | Path) -> dict[str, Clips]:
    """``{policy: Clips}`` from a file :func:`clips_npz` wrote."""
    with np.load(path) as z:
        per_policy: dict[str, dict] = {}
        for key in z.files:
            policy, name = key.rsplit(".", 1)
            per_policy.setdefault(policy, {})[name] = z[key]
    return {p: Clips(a) for p, a in per_policy.items()}
