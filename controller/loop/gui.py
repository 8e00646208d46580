"""Watching an episode in sumo-gui (``gui=true``, docs/evaluation.md, Watching an episode): what the
controller does and what it believed, drawn into SUMO's own view through TraCI.

:class:`SumoGui` is built once per evaluation job and passed to every policy's episode
(:func:`controller.loop.episode.run_episode` ``gui=``). It opens sumo-gui for the first policy and reloads
the next policies' simulations into the same window (TraCI ``load``), so the policies play one after the
other; :meth:`SumoGui.close` ends it after the last. It is also the episode's per-step hook
(:mod:`controller.loop.hooks`): once the policy drives, the view follows the ego at ``view_width_m``, the
ego has its own colour, the vehicles the controller predicts and its leaders (left, own, right lane) are
highlighted, each predicted vehicle's forecast is a polyline (the most likely maneuver; the CS-LSTM's
other maneuver modes thinner), the ego's NMPC plan likewise, the chosen lane is shaded ahead of the ego
and each lane's cost J of the last decision (Algorithm 1) is written on it. sumo-gui runs without a
delay of its own, so the warm-up passes quickly; from the take-over on, each step is paced to
``delay_ms`` of wall time (100 ms per 0.1 s step: real time).
"""

from __future__ import annotations

import math
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.loop.clips import cost_text
from controller.loop.ego import EgoParams
from controller.loop.hooks import EpisodeHook, StepView
from controller.loop.sumo_env import EGO_ID, SumoEpisode, SumoLauncher
from controller.mpc.vehicle import State
from datagen.road import LEFT, Road
from datagen.scenario import start_sumo

VIEW = "View #0"
"""sumo-gui's default view."""
PREFIX = "lanechange-mpc"
"""Prefix of the ids of the shapes and POIs drawn here (apart from SUMO's own)."""
LABEL_PARAM = "label"
"""The POI parameter that holds a label's text."""
LANE_NAMES = {LEFT: "left", 0: "keep", -LEFT: "right"}


@dataclass(frozen=True)
class GuiParams:
    """conf/gui_view/default.yaml: sumo-gui's playback and what is drawn."""

    delay_ms: float  # ms of wall time per step once the policy drives (its own computing included)
    keep_open: bool  # sumo-gui stays open after the last policy (until its window is closed)
    draw_modes: bool  # draw the predictor's other maneuver modes (where it has them)
    window_size: tuple  # px (width, height) of sumo-gui's window
    view_width_m: float  # m of road across the view, which follows the ego
    label_ahead_m: float  # m ahead of the ego's front where each lane's cost is written
    status_offset_m: float  # m left of the road's left edge where the status line is written
    label_size_px: float  # text size of the labels
    forecast_width_m: float  # line width of the most likely forecast
    mode_width_m: float  # line width of the other maneuver modes
    plan_width_m: float  # line width of the ego's NMPC plan
    ego_color: tuple  # RGBA 0-255
    predicted_color: tuple  # vehicles predicted (and not a leader) and their forecasts
    leader_color: tuple  # the ego's leaders in the left, own and right lane and their forecasts
    mode_alpha: int  # 0-255, opacity of the other maneuver modes
    plan_color: tuple
    lane_color: tuple  # the chosen lane's shading
    label_color: tuple

    def __post_init__(self) -> None:
        if not self.delay_ms >= 0 or not self.view_width_m > 0 or len(self.window_size) != 2:
            raise ValueError(
                f"gui: need gui_delay_ms >= 0, gui_view.view_width_m > 0 and a window_size [width, height], "
                f"got {self.delay_ms}, {self.view_width_m}, {self.window_size}"
            )


def _rgba(c) -> tuple[int, int, int, int]:
    c = tuple(int(v) for v in c)
    return c if len(c) == 4 else (*c, 255)


def _settings_xml(p: GuiParams) -> str:
    """A sumo-gui view scheme that draws vehicles as simple shapes (not triangles) at any zoom and writes
    each POI's ``LABEL_PARAM`` parameter centred on it (the labels drawn here)."""
    color = ",".join(str(v) for v in _rgba(p.label_color))
    return (
        "<viewsettings>\n"
        f'  <scheme name="{PREFIX}">\n'
        '    <vehicles vehicleQuality="2"/>\n'
        f'    <pois poiText_show="1" poiTextParam="{LABEL_PARAM}" poiText_size="{p.label_size_px:g}" '
        f'poiText_color="{color}" poiText_bgColor="0,0,0,170" poiText_constantSize="1" poi_minSize="0"/>\n'
        "  </scheme>\n"
        "</viewsettings>\n"
    )


class SumoGui(EpisodeHook):
    """sumo-gui for one evaluation job: the window (kept across policies) and the drawing (a hook)."""

    def __init__(self, params: GuiParams, road: Road, ego: EgoParams) -> None:
        self.params, self.road, self.ego = params, road, ego
        self.period_s = params.delay_ms / 1000.0
        self._tmp = tempfile.TemporaryDirectory(prefix="lanechange-gui-")
        self.settings = Path(self._tmp.name) / "view.xml"
        self.settings.write_text(_settings_xml(params))
        self.api = None
        self._reset()

    def _reset(self) -> None:
        """Forget what was drawn (a new simulation has none of it)."""
        self._shapes: set[str] = set()
        self._colored: dict[str, tuple] = {}  # SUMO id -> its own colour, restored when no longer highlighted
        self._pois: set[str] = set()
        self._costs: dict[int, float] = {}  # lane offset -> J of the last decision
        self._decided_t = math.nan
        self._decided_lane = -1
        self._deadline: float | None = None

    # ------------------------------------------------------------------------------------ the window
    def launcher(self) -> SumoLauncher:
        """How an episode starts its simulation in this window (:class:`SumoEpisode` ``launcher``)."""
        return SumoLauncher(start=self.open, gui=True, keep_open=self.params.keep_open)

    def open(self, cmd: list[str]):
        """Start sumo-gui with ``cmd`` or, while it is open, load ``cmd``'s simulation into it; returns the
        TraCI module. sumo-gui's ``load`` reads the network again from the path it first loaded it from
        (SUMO 1.28), so the network and routes files are copied to fixed paths of this session first."""
        w, h = self.params.window_size
        args = [*cmd, "--gui-settings-file", str(self.settings), "--window-size", f"{w},{h}"]
        for opt in ("--net-file", "--route-files"):
            i = args.index(opt) + 1
            fixed = Path(self._tmp.name) / Path(args[i]).name
            shutil.copyfile(args[i], fixed)
            args[i] = str(fixed)
        self._reset()
        if self.api is not None:
            try:
                self.api.load(args[1:])
                return self.api
            except Exception:  # noqa: BLE001 - the window was closed: open a new one
                self._close_connection(wait=False)
        self.api = start_sumo(args, gui=True)
        return self.api

    def _close_connection(self, wait: bool) -> None:
        api, self.api = self.api, None
        if api is not None:
            try:
                api.close(wait=wait)
            except Exception:  # noqa: BLE001 - already gone (the window was closed)
                pass

    def close(self) -> None:
        """End the session after the last policy: sumo-gui quits or, with ``keep_open``, stays open and
        this returns once its window is closed."""
        self._close_connection(wait=self.params.keep_open)
        self._tmp.cleanup()

    # ------------------------------------------------------------------------------------ the hook
    def start(self, env: SumoEpisode, policy: str) -> None:
        api = env.api
        api.vehicle.setColor(EGO_ID, _rgba(self.params.ego_color))
        api.gui.setSchema(VIEW, PREFIX)
        api.gui.trackVehicle(VIEW, EGO_ID)
        (x0, _), (x1, _) = api.gui.getBoundary(VIEW)
        api.gui.setZoom(VIEW, api.gui.getZoom(VIEW) * (x1 - x0) / self.params.view_width_m)
        self._deadline = None

    def step(self, env: SumoEpisode, view: StepView) -> None:
        api = env.api
        self._drawn: set[str] = set()  # the polylines drawn this step (the others are removed)
        self._highlight(api, view)
        self._forecasts(api, view)
        self._plan(api, view)
        self._decision(api, view)
        self._pace()

    # ------------------------------------------------------------------------------------ drawing
    def _highlight(self, api, view: StepView) -> None:
        p = self.params
        sid = view.sumo_ids()
        leaders = {nb.vid for nb in view.nbrs.leaders.values() if nb is not None}
        predicted = set(view.driver.last_predictions) if view.driver is not None else set()
        want = {sid[v]: _rgba(p.predicted_color) for v in predicted - leaders if v in sid}
        want |= {sid[v]: _rgba(p.leader_color) for v in leaders if v in sid}
        for s in [s for s in self._colored if s not in want]:
            try:
                api.vehicle.setColor(s, self._colored.pop(s))
            except Exception:  # noqa: BLE001 - the vehicle has left the simulation
                pass
        for s, color in want.items():
            if s not in self._colored:
                self._colored[s] = api.vehicle.getColor(s)
            api.vehicle.setColor(s, color)

    def _polyline(self, api, name: str, xy: np.ndarray, color: tuple, width: float, layer: int) -> None:
        """Draw or move the polyline ``name`` through the points ``xy (n, 2)`` (SUMO x, y)."""
        shape = [(float(a), float(b)) for a, b in xy if math.isfinite(a) and math.isfinite(b)]
        if len(shape) < 2:
            return
        if name in self._shapes:
            api.polygon.setShape(name, shape)
            api.polygon.setColor(name, color)
        else:
            api.polygon.add(name, shape, color, fill=False, layer=layer, lineWidth=width)
            self._shapes.add(name)
        self._drawn.add(name)

    def _forecasts(self, api, view: StepView) -> None:
        p = self.params
        drv = view.driver
        if drv is not None:
            sid = view.sumo_ids()
            leaders = {nb.vid for nb in view.nbrs.leaders.values() if nb is not None}
            for v, traj in drv.last_predictions.items():
                color = _rgba(p.leader_color if v in leaders else p.predicted_color)
                tag = f"{PREFIX}.forecast.{sid.get(v, v)}"
                self._polyline(api, tag, traj[:, ::-1], color, p.forecast_width_m, layer=120)
                if p.draw_modes and v in drv.last_modes:
                    modes, probs = drv.last_modes[v]
                    faint = (*color[:3], int(p.mode_alpha))
                    for m in np.argsort(probs)[::-1][1:]:  # the most likely mode is the forecast itself
                        self._polyline(api, f"{tag}.mode{m}", modes[m][:, ::-1], faint, p.mode_width_m, 119)
        for name in [n for n in self._shapes if ".forecast." in n and n not in self._drawn]:
            api.polygon.remove(name)
            self._shapes.discard(name)

    def _plan(self, api, view: StepView) -> None:
        p = self.params
        drv = view.driver
        name = f"{PREFIX}.plan"
        res = drv.last_control if drv is not None else None
        if res is not None and np.all(np.isfinite(res.trajectory)):
            # Row 0 is the state this step started from; sumo-gui shows the ego at row 1 after the step.
            xy = res.trajectory[1:, [State.x, State.y]]
            self._polyline(api, name, xy, _rgba(p.plan_color), p.plan_width_m, layer=121)
        elif name in self._shapes:
            api.polygon.remove(name)
            self._shapes.discard(name)

    def _poi(self, api, name: str, x: float, y: float, text: str) -> None:
        """A label: an invisible POI whose ``LABEL_PARAM`` the view scheme writes."""
        if name in self._pois:
            api.poi.setPosition(name, x, y)
        else:
            api.poi.add(name, x, y, (0, 0, 0, 0), layer=130, width=0.1, height=0.1)
            self._pois.add(name)
        api.poi.setParameter(name, LABEL_PARAM, text)

    def _decision(self, api, view: StepView) -> None:
        p, road = self.params, self.road
        info = view.info
        if any(math.isfinite(c) for c in info.costs.values()):  # a decision was taken this step
            self._costs = dict(info.costs)
            self._decided_t = view.t
            self._decided_lane = view.lane
        x = view.x + p.label_ahead_m
        for off, label in LANE_NAMES.items():  # offsets from the lane of the last decision
            lane = self._decided_lane + off if math.isfinite(self._decided_t) else view.lane + off
            name = f"{PREFIX}.cost.{label}"
            if view.driver is None or not road.has_lane(lane):
                text = ""
            else:
                text = f"{label}: J = {cost_text(self._costs.get(off, math.nan))}"
                if lane == info.target_lane:
                    text = f">> {text} (chosen)"
            self._poi(
                api, name, x, float(road.lane_center(lane)) if road.has_lane(lane) else road.y_max, text
            )
        target = info.target_lane if view.driver is not None else view.lane
        self._lane_band(api, view, target)
        if view.driver is None:
            status = f"{view.policy}: SUMO's own driver, {view.speed:.1f} m/s, t = {view.t:.1f} s"
        else:
            age = view.t - self._decided_t
            decided = f"decided {age:.1f} s ago" if math.isfinite(age) else "no decision yet"
            status = (
                f"{view.policy}: lane {view.lane} -> {target}, {view.speed:.1f} m/s, "
                f"t = {view.t:.1f} s, J {decided}"
            )
        self._poi(api, f"{PREFIX}.status", view.x, road.y_max + p.status_offset_m, status)

    def _lane_band(self, api, view: StepView, lane: int) -> None:
        """Shade the chosen lane from the ego's rear to the cost labels."""
        name = f"{PREFIX}.lane"
        y = float(self.road.lane_center(lane))
        h = self.road.lane_width / 2.0
        x0, x1 = view.x - self.ego.length, view.x + self.params.label_ahead_m
        shape = [(x0, y - h), (x1, y - h), (x1, y + h), (x0, y + h)]
        if name in self._shapes:
            api.polygon.setShape(name, shape)
        else:
            api.polygon.add(name, shape, _rgba(self.params.lane_color), fill=True, layer=10)
            self._shapes.add(name)

    def _pace(self) -> None:
        """Hold each step to ``delay_ms`` of wall time (what the loop computed in the step counts in)."""
        now = time.perf_counter()
        if self._deadline is not None and now < self._deadline:
            time.sleep(self._deadline - now)
            now = self._deadline
        self._deadline = now + self.period_s
