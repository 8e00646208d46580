"""One closed-loop episode as a stepped object: perceive -> predict -> decide (MPC, Algorithm 1) ->
control (NMPC) -> plant -> move the ego in SUMO -> step SUMO, every 0.1 s (docs/evaluation.md), or the
``sumo`` baseline where SUMO's own IDM + LC2013 drive the ego.

:class:`Episode` does the stepping (:meth:`Episode.reset`, :meth:`Episode.step`); what is kept of it is
its hooks' (:mod:`controller.loop.hooks`). :func:`run_episode` is the loop over it with the trace
(:mod:`controller.loop.trace`) and the in-loop prediction score (:mod:`controller.loop.scoring`).
"""

from __future__ import annotations

import math
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from controller.loop.anticipation import LaneChangeAnticipation
from controller.loop.driver import MPCDriver, StepInfo
from controller.loop.ego import EgoParams
from controller.loop.events import event_summary
from controller.loop.gui import SumoGui
from controller.loop.hooks import EpisodeHook, StepView
from controller.loop.params import AnticipationParams, LoopParams, ReactionParams
from controller.loop.perception import Perception, PerceptionParams
from controller.loop.risk import EnvelopeExceedance, PhantomBrakes
from controller.loop.scenarios import EgoPose, EventScript, Scenario
from controller.loop.scoring import PredictionScoring
from controller.loop.sumo_env import EGO_ID, LIBSUMO, SumoEpisode, SumoLauncher
from controller.loop.trace import TraceRecorder
from controller.mpc.vehicle import Input, State
from datagen.perturbations import Perturbations
from datagen.road import Road
from datagen.scenario import Flow, SumoOptions

SUMO_POLICY = "sumo"


@dataclass
class EpisodeSpec:
    flow: Flow | None  # None: the traffic is a replayed recording's (EpisodeSetup.make_env)
    seed: int
    duration: float  # s of ego driving
    policy: str
    warmup_time: float  # s of traffic before the ego enters
    traffic_tail_s: float  # s of traffic demand after the episode's end (conf/evaluate.yaml evaluation)
    scripted: tuple = ()  # vehicles inserted with the ego (test scenarios; sumo_env.InsertedVehicle)
    scenario: Scenario | None = None  # a scripted event near the ego (controller/loop/scenarios.py)


@dataclass
class EpisodeSetup:
    """Everything one policy's episode is built from (``controller.experiment.config.episode_setup``
    builds it from the evaluation's config). ``make_driver()`` builds the :class:`MPCDriver` (None for
    the ``sumo`` policy); ``reaction`` says how a scenario's reaction time is found."""

    spec: EpisodeSpec
    road: Road
    sumo: SumoOptions
    perturbations: Perturbations
    ego: EgoParams
    loop: LoopParams
    perception: PerceptionParams
    anticipation: AnticipationParams
    make_driver: Callable[[], MPCDriver] | None = None
    reaction: ReactionParams | None = None
    make_env: Callable[[SumoLauncher], SumoEpisode] | None = None
    """The episode's SUMO side from its launcher (None: :class:`SumoEpisode`, the spec's flow and seed;
    a replayed recording: :class:`controller.replay.traffic.ReplayEpisode`)."""

    def __post_init__(self) -> None:
        if self.spec.scenario is not None and self.reaction is None:
            raise ValueError(
                "episode: a scenario needs the reaction parameters (conf/evaluate.yaml reaction)"
            )
        if self.spec.policy != SUMO_POLICY and self.make_driver is None:
            raise ValueError(f"episode: policy '{self.spec.policy}' needs a driver (make_driver)")


class Episode:
    """One policy on one flow and seed. :meth:`reset` runs the warm-up, inserts the ego (and a
    scenario's vehicles), lets SUMO drive it until the perception has full histories and hands it to
    the policy; :meth:`step` advances 0.1 s. ``hooks`` observe it; ``gui``: run in sumo-gui and draw
    there (a hook itself). Use as a context manager, or :meth:`close` it."""

    def __init__(self, setup: EpisodeSetup, hooks: Sequence[EpisodeHook] = (), gui: SumoGui | None = None):
        self.setup = setup
        spec = setup.spec
        self.hooks = (*hooks, gui) if gui is not None else tuple(hooks)
        self.dt = setup.sumo.step_length
        self.n_steps = int(round(spec.duration / self.dt))
        self.k = 0
        self.driver: MPCDriver | None = None
        self.script: EventScript | None = (
            spec.scenario.script(setup.road) if spec.scenario is not None else None
        )
        launcher = gui.launcher() if gui is not None else LIBSUMO
        if setup.make_env is not None:
            self.env = setup.make_env(launcher)
        else:
            self.env = SumoEpisode(
                setup.road,
                spec.flow,
                spec.seed,
                setup.sumo,
                setup.perturbations,
                setup.ego,
                warmup_time=spec.warmup_time,
                end_time=spec.warmup_time + spec.duration + spec.traffic_tail_s,
                context_range=setup.loop.context_range,
                launcher=launcher,
                eager_insert=spec.scenario is not None,
            )

    @property
    def done(self) -> bool:
        """Whether the episode's ``duration`` has been driven."""
        return self.k >= self.n_steps

    def reset(self) -> None:
        """Warm-up, ego insertion and history; then the policy takes the ego over."""
        env, setup = self.env, self.setup
        env.warm_up()
        env.add_scripted(setup.spec.scripted)
        env.insert_ego()
        self.perception = Perception(setup.perception, setup.road, setup.ego.length)
        # The ego enters under SUMO's driving for every policy alike, until perception has full histories.
        for k in range(-setup.perception.history_frames - 1, 0):
            obs, _ = env.surroundings()
            truth = env.ego_truth()
            self.perception.observe(k, EGO_ID, truth.lat, truth.lon, obs)
            self._each("perceived", env, self.perception)
            env.step()
        truth = env.ego_truth()
        if setup.spec.policy != SUMO_POLICY:
            self.driver = setup.make_driver()
            env.take_over_ego()
            yaw = math.radians(90.0 - truth.angle_deg)
            self.driver.reset(np.array([truth.lon, truth.lat, yaw, truth.speed, 0.0, 0.0]))
        else:
            env.release_ego()
        self._each("start", env, setup.spec.policy)
        self.k = 0

    def step(self) -> StepView:
        """Perceive, decide and control (the timed step), place the ego, let the scenario act, step SUMO."""
        env, driver, k = self.env, self.driver, self.k
        t_step = time.perf_counter()
        obs, widths = env.surroundings()
        x, y, yaw, speed, accel = self._ego_state()
        self.perception.observe(k, EGO_ID, y, x, obs)
        nbrs = self.perception.neighbours()
        info = driver.step(self.perception, nbrs) if driver is not None else StepInfo()
        step_ms = (time.perf_counter() - t_step) * 1e3
        self._each("perceived", env, self.perception)
        if driver is not None:
            X = driver.X
            env.place_ego(X[State.x], X[State.y], X[State.phi], X[State.u])
        lane = int(self.setup.road.lane_of(y))
        view = StepView(
            k=k,
            t=k * self.dt,
            policy=self.setup.spec.policy,
            x=x,
            y=y,
            yaw=yaw,
            speed=speed,
            accel=accel,
            lane=lane,
            obs=obs,
            widths=widths,
            perception=self.perception,
            nbrs=nbrs,
            info=info,
            driver=driver,
            step_ms=step_ms,
        )
        self._each("step", env, view)
        if self.script is not None:  # the event acts on SUMO before its step, like the ego's placement
            self.script.step(env, EgoPose(view.t, x, lane, speed))
        env.step()
        view.sumo_collision = env.sumo_collision()
        if not env.ego_alive():
            raise RuntimeError(f"the ego left the simulation at t = {view.t:.1f} s (road too short?)")
        self._each("stepped", env, view)
        self.k += 1
        return view

    def _ego_state(self) -> tuple[float, float, float, float, float]:
        """The ego's x, y (m), yaw (rad), speed (m/s) and applied acceleration (m/s^2): the plant's under
        an MPC policy, SUMO's under the ``sumo`` policy."""
        if self.driver is not None:
            X = self.driver.X
            return X[State.x], X[State.y], X[State.phi], X[State.u], self.driver.u_prev[Input.a]
        truth = self.env.ego_truth()
        return truth.lon, truth.lat, math.radians(90.0 - truth.angle_deg), truth.speed, truth.accel

    def _each(self, method: str, *args) -> None:
        for hook in self.hooks:
            getattr(hook, method)(*args)

    def close(self) -> None:
        self.env.close()

    def __enter__(self) -> Episode:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def run_episode(
    setup: EpisodeSetup, hooks: Sequence[EpisodeHook] = (), gui: SumoGui | None = None
) -> tuple[dict, pd.DataFrame]:
    """Run one policy's episode to its end; returns (summary, per-step trace). The summary is the
    trace's figures, the in-loop prediction score, the phantom brakes and the envelopes' exceedance
    (:mod:`controller.loop.risk`), the lane-change anticipation of the policy's prediction
    (:mod:`controller.loop.anticipation`) and, with a scenario, its event figures
    (:func:`controller.loop.events.event_summary`)."""
    dt, loop = setup.sumo.step_length, setup.loop
    trace = TraceRecorder(loop, dt, setup.road, setup.ego.length, setup.ego.width)
    scoring = PredictionScoring(loop.score_horizons_frames, dt)
    phantoms = PhantomBrakes(
        setup.road, dt, setup.ego.length, loop.min_gap, loop.phantom_brake_mps2, loop.phantom_horizon_s
    )
    exceedance = EnvelopeExceedance(setup.road, loop.score_horizons_frames, dt)
    anticipation = LaneChangeAnticipation(setup.road, dt, setup.anticipation)
    with Episode(setup, (trace, scoring, phantoms, exceedance, anticipation, *hooks), gui) as episode:
        episode.reset()
        while not episode.done:
            episode.step()
    frame = trace.frame()
    out = (
        trace.summary()
        | scoring.summary()
        | phantoms.summary()
        | exceedance.summary()
        | anticipation.summary()
    )
    if episode.script is not None:
        out |= event_summary(frame, episode.script, setup.reaction)
    return out, frame


def failed_episode(exc: BaseException) -> dict:
    return {
        "failed": True,
        "reason": f"{type(exc).__name__}: {exc}",
        "traceback": traceback.format_exc(limit=5),
    }
