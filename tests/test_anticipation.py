"""The lane-change anticipation triggers (cslstm.anticipation) on hand-built tracks."""

import math

import numpy as np
import pytest

from cslstm import anticipation as an

RATE_HZ = 10.0


def _tracks():
    """Two lane changes crossing at t = 10 s, samples every 0.1 s over the 5 s before: the first announced
    by its maneuver probability 2 s ahead (0.9 from t = 8 s on, a single early blip at 6 s), the second
    never (0.1 throughout); and 100 lane-keeping samples, 3 of them at 0.9."""
    t = np.arange(5.0, 10.0, 1 / RATE_HZ)
    p_a = np.where(t >= 8.0 - 1e-9, 0.9, 0.1)
    p_a[np.isclose(t, 6.0)] = 0.9
    p_b = np.full(len(t), 0.1)
    event = np.concatenate([np.zeros(len(t), int), np.ones(len(t), int)])
    keep = np.full(100, 0.1)
    keep[:3] = 0.9
    return event, np.concatenate([t, t]), np.concatenate([p_a, p_b]), np.array([10.0, 10.0]), keep


def test_trigger_announced_two_seconds_ahead_and_never():
    event, t, score, t_c, keep = _tracks()
    antic = an.anticipation_s(event, t, score, t_c, 0.5)
    assert antic == pytest.approx([2.0, 0.0])
    # order of the samples does not matter
    perm = np.random.default_rng(0).permutation(len(t))
    assert an.anticipation_s(event[perm], t[perm], score[perm], t_c, 0.5) == pytest.approx([2.0, 0.0])
    # a threshold above every probability announces nothing; one below every probability the whole window
    assert an.anticipation_s(event, t, score, t_c, 0.95) == pytest.approx([0.0, 0.0])
    assert an.anticipation_s(event, t, score, t_c, 0.05) == pytest.approx([5.0, 5.0])
    s = an.summarise(antic, np.array([1.5, 1.5]))
    assert s["announced_share"] == 0.5 and s["median_s"] == pytest.approx(1.0)
    assert s["median_before_onset_s"] == pytest.approx(-0.5)  # (2 - 1.5 + 0 - 1.5) / 2


def test_false_alarm_rate_and_matched_threshold():
    _, _, _, _, keep = _tracks()
    assert an.false_alarm_rate(keep, 0.5) == pytest.approx(0.03)
    th = an.threshold_at_rate(keep, 0.05)
    assert an.false_alarm_rate(keep, th) <= 0.05 and th <= 0.9  # the 3 % alarms fit under 5 %
    th = an.threshold_at_rate(keep, 0.01)
    assert an.false_alarm_rate(keep, th) == 0.0 and th > 0.9  # 1 % forbids them
    assert math.isnan(an.false_alarm_rate(np.zeros(0), 0.5))


def test_roc_auc():
    assert an.roc_auc(np.array([2.0, 3.0]), np.array([0.0, 1.0])) == 1.0
    assert an.roc_auc(np.array([0.0]), np.array([1.0])) == 0.0
    assert an.roc_auc(np.array([1.0, 1.0]), np.array([1.0])) == 0.5
    assert math.isnan(an.roc_auc(np.zeros(0), np.ones(3)))


def test_footprint_onset_crossing():
    # a path drifting left from 0 to 2 m over the horizon, the line at 1.6 m on the left, at -1.6 m right
    path = np.linspace(0.0, 2.0, 30)[None, :].repeat(2, 0)
    d = an.footprint_depth(path, np.array([1.6, -1.6]), np.array([1.0, -1.0]))
    assert d == pytest.approx([0.4, -1.6])  # 0.4 m into the left lane; 1.6 m short of the right line
    assert an.footprint_depth(path[:1], np.array([np.nan]), np.array([1.0]))[0] == -np.inf
    # a track at its lane center (0), a blip, back, then a steady drift towards +1 crossing at 1.6
    lat = np.array([0.0, 0.0, 0.2, 0.0, 0.0, 0.1, 0.5, 1.0, 1.5, 1.7])
    assert an.onset_index(lat, 0.0, 1.0, 0.05) == 5
    assert an.crossing_index(lat, 1.6, 1.0) == 9
    assert an.crossing_index(lat, -1.6, -1.0) == -1


def test_class_report():
    r = an.class_report(np.array([[8, 2, 0], [1, 3, 0], [0, 0, 0]]))
    assert r["recall"][:2] == pytest.approx([0.8, 0.75])
    assert r["precision"][:2] == pytest.approx([8 / 9, 0.6])
    assert math.isnan(r["recall"][2])
