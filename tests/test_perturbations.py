"""Random slow-downs (datagen/perturbations.py): each vehicle's own generator, keyed by (seed, vehicle id),
so a vehicle's schedule does not depend on the other vehicles, and identical traffic under every policy."""

from conftest import KeepSlowdowns, compose_config

from controller.experiment.setup import episode_setup
from controller.loop.episode import run_episode
from controller.loop.sumo_env import SumoEpisode
from datagen.perturbations import Perturbations, vehicle_key
from datagen.scenario import Flow


class _FakeApi:
    """The two TraCI calls the slow-downs make, with a settable clock."""

    def __init__(self):
        self.time = 0.0
        self.calls = []
        self.simulation = self
        self.vehicle = self

    def getTime(self):  # noqa: N802 - TraCI's name
        return self.time

    def slowDown(self, vid, speed, duration):  # noqa: N802 - TraCI's name
        self.calls.append((self.time, vid, speed, duration))


def _run(params, seed, present):
    """Apply the slow-downs once a second for 600 s; ``present(t)`` lists the vehicles on the road."""
    api, sd = _FakeApi(), params.process(seed, speed_limit=25.0)
    for t in range(600):
        api.time = float(t)
        sd.apply(api, present(t))
    return sd, api


def test_a_vehicles_schedule_does_not_depend_on_the_others():
    params = Perturbations(rate_per_hour=600.0, speed_factor=(0.4, 0.8), duration_s=(2.0, 5.0))
    everyone, _ = _run(params, 7, lambda t: ["a", "b", "c"])
    # "b" leaves at 100 s and "d" comes in at 200 s: with one shared generator every later draw of
    # "a" and "c" would shift
    others, api = _run(
        params, 7, lambda t: ["a", "c"] + (["b"] if t < 100 else []) + (["d"] if t >= 200 else [])
    )
    for vid in ("a", "c"):
        assert len(everyone.schedule[vid]) > 30  # 600 per hour over 600 s: ~100 each
        assert everyone.schedule[vid] == others.schedule[vid]
    assert others.seen["b"] == [0.0, 99.0] and others.seen["d"] == [200.0, 599.0]
    assert everyone.schedule["b"][: len(others.schedule["b"])] == others.schedule["b"]
    assert [(c[1], c[2], c[3]) for c in api.calls if c[1] == "a"] == [
        (v, s.speed, s.duration_s) for v, s in (("a", s) for s in everyone.schedule["a"])
    ]
    for s in everyone.schedule["a"]:
        assert 0.4 * 25.0 <= s.speed <= 0.8 * 25.0 and 2.0 <= s.duration_s <= 5.0
    other_seed, _ = _run(params, 8, lambda t: ["a", "b", "c"])
    assert other_seed.schedule["a"] != everyone.schedule["a"]


def test_vehicle_key_is_stable_across_processes():
    assert vehicle_key("dense_car_flow.12") == 229232644  # zlib.crc32, not Python's salted hash()


def test_active_while_a_slow_down_runs():
    api, sd = _FakeApi(), Perturbations(3600.0, (0.4, 0.8), (2.0, 5.0)).process(7, speed_limit=25.0)
    sd.apply(api, ["a"])  # rate 3600 per hour: one slow-down a second
    first = sd.schedule["a"][0]
    assert sd.active("a", first.time_s + 1.0) and not sd.active("a", first.time_s + 5.1)
    assert not sd.active("b", 0.0)


def test_no_slow_downs_at_rate_zero():
    sd, api = _run(Perturbations(0.0, (0.4, 0.8), (2.0, 5.0)), 7, lambda t: ["a", "b"])
    assert sd.schedule == {} and api.calls == []


def test_same_vehicle_same_slow_downs_under_two_policies(monkeypatch):
    """Two policies on the same flow and seed: every vehicle that exists in both runs gets the same
    slow-downs (start time, target speed, duration) over the time it is on the road in both. In the
    second run one vehicle also leaves the road early (as a vehicle the ego hurries along leaves
    sooner): with one generator shared by all vehicles, every other vehicle's later slow-downs would shift."""
    cfg = compose_config(
        "evaluate", ["duration=20", "perturbations.rate_per_hour=720", "evaluation.traffic_tail_s=60"]
    )
    flow = Flow.from_config("dense", cfg.flow_defs.dense)
    leaves_early = "dense_car_flow.10"
    step = SumoEpisode.step

    def step_and_remove(env):  # the second run: leaves_early is taken off the road at 50 s
        step(env)
        if env.api.simulation.getTime() == 50.0:
            env.api.vehicle.remove(leaves_early)

    runs, traces = {}, {}
    for policy in ("sumo", "frozen_time"):
        if policy == "frozen_time":
            monkeypatch.setattr(SumoEpisode, "step", step_and_remove)
        got = []
        setup = episode_setup(cfg, policy, flow, 7, duration=20.0, warmup=40.0)
        _, traces[policy] = run_episode(setup, (KeepSlowdowns(got),))
        runs[policy] = got[0]
    a, b = runs["sumo"], runs["frozen_time"]
    assert (traces["sumo"]["x"].to_numpy() != traces["frozen_time"]["x"].to_numpy()).any()  # the egos differ
    assert b.seen[leaves_early][1] < 51.0 < a.seen[leaves_early][1]
    both = sorted(a.seen.keys() & b.seen.keys())
    compared = 0
    for vid in both:
        until = min(a.seen[vid][1], b.seen[vid][1])  # on the road in both runs up to here
        sa = [s for s in a.schedule.get(vid, []) if s.time_s <= until]
        sb = [s for s in b.schedule.get(vid, []) if s.time_s <= until]
        assert a.seen[vid][0] == b.seen[vid][0] and sa == sb, vid
        compared += len([s for s in sa if s.time_s > 50.0])
    assert len(both) > 40 and compared > 100  # 720 per hour: many slow-downs after the early exit
