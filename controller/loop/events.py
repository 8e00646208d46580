"""A scenario's figures of one episode (docs/scenarios.md, Metrics): the hardest ego braking and when the ego
started reacting to the scripted event, from the episode's trace (:mod:`controller.loop.trace`)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from controller.loop.params import ReactionParams
from controller.loop.scenarios import EventScript

EVENT_KEYS = (
    "hard_brake_max_mps2",
    "reaction_time_s",
    "reaction_to_crossing_s",
    "reaction_counted",
    "reaction_excluded",
    "reaction_none",
    "event_missed",
)
"""The per-episode keys of :func:`event_summary` (with a scenario only), besides its event log."""


def event_summary(trace: pd.DataFrame, script: EventScript, params: ReactionParams) -> dict:
    """The scenario's figures of one episode: the hardest ego braking, and when the ego started reacting
    to the event (:func:`reaction_time`): ``reaction_time_s`` from the event's onset
    (:attr:`EventScript.reaction_onset_s`: the cut-in car's first lateral motion, the leader's brake
    onset, the truck's insertion; ``event_onset_s``), with its status (``reaction_counted``,
    ``_excluded``, ``_none``), and ``reaction_to_crossing_s`` from a cut-in car's line crossing (NaN
    without a crossing, or where that reaction is not counted); ``events`` is the script's log,
    ``event_reference_s`` the event's reference time (s since the take-over; NaN: the event did not
    happen, ``event_missed``)."""
    accel = trace["accel"].to_numpy(float) if len(trace) else np.zeros(0)
    out = {"hard_brake_max_mps2": float(max(0.0, -np.min(accel))) if len(accel) else math.nan}
    ref, onset, crossing = script.reference_s, script.reaction_onset_s, script.crossing_s
    out["event_reference_s"] = ref
    out["event_onset_s"] = onset
    out["event_missed"] = int(math.isnan(ref))
    missed = math.isnan(ref) or math.isnan(onset)
    status, rt = ("missed", math.nan) if missed else reaction_time(trace, onset, params)
    out["reaction_time_s"] = rt
    out["reaction_to_crossing_s"] = (
        math.nan if math.isnan(crossing) else reaction_time(trace, crossing, params)[1]
    )
    out["reaction_counted"] = int(status == "counted")
    out["reaction_excluded"] = int(status == "excluded")
    out["reaction_none"] = int(status == "none")
    out["events"] = list(script.log)
    return out


def reaction_time(trace: pd.DataFrame, reference_s: float, params: ReactionParams) -> tuple[str, float]:
    """When the ego starts reacting to an event at ``reference_s`` (s, the trace's ``t``): the first step
    from ``before_s`` before it to ``after_s`` after it at which its commanded acceleration drops below
    ``brake_mps2`` or it starts a lane change away (its target lane, or its lane, differs from the lane
    it was in), minus ``reference_s`` (negative: before). Returns (status, seconds): ``counted`` with
    the time; ``excluded`` (NaN) when at the window's start the ego was already braking or changing
    lanes; ``none`` (NaN) when it did neither within the window."""
    t = trace["t"].to_numpy(float)
    win = np.flatnonzero(
        (t >= reference_s - params.before_s - 1e-9) & (t <= reference_s + params.after_s + 1e-9)
    )
    if not len(win):
        return "none", math.nan
    accel = trace["accel"].to_numpy(float)[win]
    lane = trace["lane"].to_numpy(int)[win]
    target = trace["target_lane"].to_numpy(int)[win]
    lane0 = lane[0]
    changing = (target != lane0) | (lane != lane0)
    braking = accel < params.brake_mps2
    if braking[0] or changing[0]:
        return "excluded", math.nan
    react = np.flatnonzero(braking | changing)
    if not len(react):
        return "none", math.nan
    return "counted", float(t[win[react[0]]] - reference_s)
