"""Which recorded vehicle the ego takes over, and when (conf/traffic/replay.yaml ``ego``, ``take_over_s``,
``min_drive_s``, ``max_egos``).

A take-over is (log, vehicle, frame): the ego replaces the vehicle from ``frame - history - 2`` on
(following its log while the perception fills its history), and the policy drives it from ``frame`` for
the vehicle's remaining log time (or ``duration`` if shorter). ``ego=auto`` chooses, per log, up to
``max_egos`` vehicles (cars where the log tells classes) whose log lasts at least ``take_over_s`` before
and ``min_drive_s`` after the take-over and whose recorded box overlaps no other vehicle's from its first
frame on (:func:`clear_of_others`), spread evenly over the log's candidates in order of entry (the next
clear one where the one at an even spacing is not); an id takes that vehicle in every log that holds it.
Episodes are named ``<log>_v<id>_f<frame>``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.replay.log import FRAME_RATE_HZ, ReplayError, ReplayLog, Track

AUTO = "auto"
TRUCK_CLASSES = ("truck", "bus")
"""Classes (lower case) ``ego=auto`` leaves out: the ego has a car's size."""


@dataclass(frozen=True)
class TakeOverRules:
    """conf/traffic/replay.yaml: who is taken over and when."""

    ego: str  # a recorded vehicle's id, or "auto"
    take_over_s: float  # s of the vehicle's log before the policy takes over (>= the perception's history)
    min_drive_s: float  # s: auto takes vehicles with at least this much log after the take-over
    max_egos: int  # auto: at most this many take-overs per log
    history_frames: int  # the perception's history (conf/evaluate.yaml perception.history_frames)

    def __post_init__(self) -> None:
        lead = (self.history_frames + 2) / FRAME_RATE_HZ
        if not self.take_over_s >= lead:
            raise ReplayError(
                f"traffic.take_over_s={self.take_over_s:g} s: the perception needs {lead:g} s of the ego's log "
                f"before the take-over (its history): choose traffic.take_over_s >= {lead:g}"
            )
        if not self.min_drive_s > 0 or self.max_egos < 1:
            raise ReplayError(
                f"traffic: need min_drive_s > 0 and max_egos >= 1, got {self.min_drive_s}, {self.max_egos}"
            )


@dataclass(frozen=True)
class TakeOver:
    """The ego replaces ``vid`` of ``log``; the policy drives from ``frame``."""

    log: str
    vid: str
    frame: int

    @property
    def name(self) -> str:
        return f"{self.log}_v{self.vid}_f{self.frame}"

    @property
    def time_s(self) -> float:
        """s since the recording's frame 0."""
        return self.frame / FRAME_RATE_HZ


def take_overs(logs: list[ReplayLog], rules: TakeOverRules) -> list[TakeOver]:
    """The take-overs of ``logs`` by ``rules`` (module docstring); a one-line :class:`ReplayError` when an
    id is in no log, or no vehicle has enough log."""
    before = int(round(rules.take_over_s * FRAME_RATE_HZ))
    after = int(round(rules.min_drive_s * FRAME_RATE_HZ))
    out = []
    if rules.ego != AUTO:
        found = [(log, log.tracks[str(rules.ego)]) for log in logs if str(rules.ego) in log.tracks]
        if not found:
            some = sorted(logs[0].tracks, key=lambda v: (len(v), v))[:5] if logs else []
            raise ReplayError(
                f"traffic.ego={rules.ego}: no vehicle {rules.ego} in the recording(s) "
                f"{[log.name for log in logs]}: choose a recorded id (e.g. {', '.join(some)}) or traffic.ego=auto"
            )
        for log, t in found:
            if t.first + before >= t.last:
                raise ReplayError(
                    f"traffic.ego={rules.ego}: its log in {log.name} lasts {len(t.lon) / FRAME_RATE_HZ:g} s, not "
                    f"more than traffic.take_over_s={rules.take_over_s} s: choose a longer track, or traffic.ego=auto"
                )
        return [TakeOver(log.name, t.vid, t.first + before) for log, t in found]
    for log in logs:
        ok = [
            t
            for t in sorted(log.tracks.values(), key=lambda t: (t.first, t.vid))
            if len(t.lon) > before + after and t.kind.lower() not in TRUCK_CLASSES
        ]
        chosen: list[int] = []
        for target in np.linspace(0, len(ok) - 1, min(rules.max_egos, len(ok))).round().astype(int):
            i = next(
                (
                    j
                    for j in range(target, len(ok))
                    if j not in chosen and clear_of_others(log, ok[j], ok[j].first)
                ),
                None,
            )
            if i is not None:
                chosen.append(i)
        out += [TakeOver(log.name, ok[i].vid, ok[i].first + before) for i in sorted(chosen)]
    if not out:
        raise ReplayError(
            f"traffic.ego=auto: no vehicle of {[log.name for log in logs]} has "
            f"{rules.take_over_s + rules.min_drive_s:g} s of log (traffic.take_over_s + traffic.min_drive_s): "
            "lower traffic.min_drive_s"
        )
    return out


def clear_of_others(log: ReplayLog, track: Track, first: int) -> bool:
    """Whether ``track``'s box overlaps no other vehicle's at any frame from ``first`` on (a box inside
    another is a recording artefact, or a collision course the ego would inherit at the take-over)."""
    for other in log.tracks.values():
        lo, hi = max(first, other.first), min(track.last, other.last)
        if other.vid == track.vid or lo > hi:
            continue
        a, b = slice(lo - track.first, hi - track.first + 1), slice(lo - other.first, hi - other.first + 1)
        lon_overlap = (other.lon[b] > track.lon[a] - track.length) & (
            other.lon[b] - other.length < track.lon[a]
        )
        lat_overlap = np.abs(other.lat[b] - track.lat[a]) < (other.width + track.width) / 2.0
        if np.any(lon_overlap & lat_overlap):
            return False
    return True
