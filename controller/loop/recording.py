"""What the perception saw over an episode, kept as training data for the predictor (docs/training.md, Training
data from the closed loop).

:class:`PerceivedTracks` collects, every step, the position of every vehicle the perception tracks (the
ego included: it is a neighbour of the vehicles around it) and turns them into the recorder's raw
:class:`datagen.simulate.FlowRecording`, which datagen's own table builder
(:func:`datagen.tables.flow_tables`) and writer turn into a dataset (``controller/experiment/dataset.py``).
A track the perception lost and found again is two vehicles, as the perception's histories restart there.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controller.loop.hooks import EpisodeHook
from controller.loop.perception import Perception
from controller.loop.sumo_env import EGO_ID, SumoEpisode
from datagen.files import atomic_write
from datagen.simulate import FlowRecording

PERCEIVED_DIR = "perceived"
"""Sub-folder of the evaluation's ``out_dir`` with each episode's perceived tracks (``dataset_out``)."""


@dataclass
class PerceivedTracks(EpisodeHook):
    """Positions ``[lateral, longitudinal]`` per (frame, perception id); ``ego_vid`` is the ego's id. As an
    episode hook it keeps every frame the perception observes, the warm-up's included, numbered by
    SUMO's step."""

    ego_vid: int = 0
    frame: list[int] = field(default_factory=list)
    vid: list[int] = field(default_factory=list)
    lat: list[float] = field(default_factory=list)
    lon: list[float] = field(default_factory=list)

    def add(self, frame: int, ego_vid: int, positions: dict[int, np.ndarray]) -> None:
        """This frame's perceived positions (:meth:`controller.loop.perception.Perception.current_positions`)."""
        self.ego_vid = int(ego_vid)
        for v, p in positions.items():
            self.frame.append(int(frame))
            self.vid.append(int(v))
            self.lat.append(float(p[0]))
            self.lon.append(float(p[1]))

    def perceived(self, env: SumoEpisode, perception: Perception) -> None:
        self.add(env.step_index, perception.vid(EGO_ID), perception.current_positions())

    def __len__(self) -> int:
        return len(self.frame)

    # ------------------------------------------------------------------------------------ files
    def save(self, path: Path) -> Path:
        """An uncompressed ``.npz`` written atomically (read back by :meth:`load`)."""
        arrays = {
            "ego_vid": np.array(self.ego_vid, dtype=np.int64),
            "frame": np.array(self.frame, dtype=np.int64),
            "vid": np.array(self.vid, dtype=np.int64),
            "lat": np.array(self.lat, dtype=np.float64),
            "lon": np.array(self.lon, dtype=np.float64),
        }

        def write(tmp):
            with open(tmp, "wb") as f:
                np.savez(f, **arrays)

        atomic_write(Path(path), write)
        return Path(path)

    @classmethod
    def load(cls, path: Path) -> PerceivedTracks:
        with np.load(path, allow_pickle=False) as z:
            return cls(
                int(z["ego_vid"]),
                z["frame"].tolist(),
                z["vid"].tolist(),
                z["lat"].tolist(),
                z["lon"].tolist(),
            )

    # ------------------------------------------------------------------------------------ tables
    def recording(self, name: str) -> tuple[FlowRecording, np.ndarray]:
        """The tracks as a :class:`FlowRecording` (vehicles 1..n, one per unbroken track, sorted by
        vehicle and frame) and the ego's ``(frames, longitudinal positions)`` stacked ``(2, m)``.

        The perception knows positions only: the vehicle types and lengths are not part of it (the
        tables do not use them), so ``vtypes`` is ``"perceived"`` and ``lengths`` NaN."""
        frame = np.asarray(self.frame, dtype=np.int64)
        vid = np.asarray(self.vid, dtype=np.int64)
        lat = np.asarray(self.lat, dtype=np.float64)
        lon = np.asarray(self.lon, dtype=np.float64)
        order = np.lexsort((frame, vid))
        frame, vid, lat, lon = frame[order], vid[order], lat[order], lon[order]
        new = np.r_[True, (np.diff(vid) != 0) | (np.diff(frame) != 1)] if len(vid) else np.zeros(0, bool)
        veh = np.cumsum(new).astype(np.int64)  # 1..n, a new vehicle at every new id or gap
        n = int(veh[-1]) if len(veh) else 0
        source = vid[new]
        rec = FlowRecording(
            name=name,
            frame=frame,
            veh=veh,
            lat=lat,
            lon=lon,
            sumo_ids=[f"perceived_{v}" for v in source.tolist()],
            vtypes=["perceived"] * n,
            lengths=np.full(n, np.nan),
        )
        ego = vid == self.ego_vid
        return rec, np.vstack([frame[ego], lon[ego]]).astype(np.float64)


def within_range(traj: np.ndarray, ego: np.ndarray, perception_range: float) -> np.ndarray:
    """Rows of a ``traj`` table (columns frame 2, localY 4) whose vehicle was within ``perception_range``
    of the ego (``ego``: its frames and longitudinal positions, :meth:`PerceivedTracks.recording`) at the
    row's frame: the vehicles the closed loop's predictor could be asked about."""
    frames = traj[:, 2].astype(np.int64)
    f_ego = ego[0].astype(np.int64)
    i = np.clip(np.searchsorted(f_ego, frames), 0, max(len(f_ego) - 1, 0))
    have = (f_ego[i] == frames) if len(f_ego) else np.zeros(len(traj), bool)
    return have & (np.abs(traj[:, 4] - ego[1][i]) <= perception_range)
