"""sumo-gui (gui=true): its command line, what controller/loop/gui.py draws (against a recording stand-in for
TraCI), and, where Xvfb is installed, real sumo-gui episodes on a virtual display."""

from __future__ import annotations

import json
import os
import select
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import ROOT, compose_config
from hydra.utils import instantiate

import controller.loop.gui as gui_module
from controller.experiment.config import ego_params, evaluation_road
from controller.experiment.setup import episode_setup
from controller.loop.driver import StepInfo
from controller.loop.episode import run_episode
from controller.loop.gui import PREFIX, SumoGui
from controller.loop.hooks import EpisodeHook, StepView
from controller.loop.perception import LaneNeighbours, Neighbour, Observation, Perception
from controller.mpc.vehicle import State
from datagen.scenario import SumoOptions, sumo_command

CKPT = ROOT / "checkpoints" / "cslstm.pt"
OPTS = SumoOptions(step_length=0.1, lanechange_duration=3.0, extra_args=())


def test_gui_command_plays_at_once_and_quits_at_the_end(tmp_path):
    net, routes = tmp_path / "n.net.xml", tmp_path / "r.rou.xml"
    gui = sumo_command(net, routes, 1, 100.0, OPTS, gui=True)
    assert Path(gui[0]).name == "sumo-gui"
    assert "--start" in gui and "--quit-on-end" in gui
    assert gui[gui.index("--delay") + 1] == "0"  # the loop paces it, the warm-up runs flat out
    kept = sumo_command(net, routes, 1, 100.0, OPTS, gui=True, gui_keep_open=True)
    assert "--start" in kept and "--quit-on-end" not in kept
    plain = sumo_command(net, routes, 1, 100.0, OPTS)
    assert Path(plain[0]).name == "sumo" and not {"--start", "--quit-on-end", "--delay"} & set(plain)


def gui_params(**overrides):
    cfg = compose_config("evaluate")
    return instantiate(cfg.gui_view, **overrides)


def make_gui(**overrides) -> SumoGui:
    cfg = compose_config("evaluate")
    return SumoGui(gui_params(**overrides), evaluation_road(cfg), ego_params(cfg))


def test_the_session_starts_sumo_gui_once_and_reloads_it_for_the_next_policy(tmp_path, monkeypatch):
    started, loaded = [], []
    api = SimpleNamespace(load=loaded.append, close=lambda wait: None)

    def fake_start(cmd, gui):
        started.append(cmd)
        return api

    monkeypatch.setattr(gui_module, "start_sumo", fake_start)
    gui = make_gui(window_size=[900, 500])
    for run in ("a", "b"):  # each episode's own temporary files
        (tmp_path / run).mkdir()
        (tmp_path / run / "highway.net.xml").write_text(f"net {run}")
        (tmp_path / run / "flows.rou.xml").write_text(f"routes {run}")
        cmd = ["sumo-gui", "--net-file", str(tmp_path / run / "highway.net.xml")]
        cmd += ["--route-files", str(tmp_path / run / "flows.rou.xml")]
        assert gui.open(cmd) is api
        shutil.rmtree(tmp_path / run)  # the episode cleans up when it closes
    assert len(started) == 1 and len(loaded) == 1  # one window, the second simulation loaded into it
    first, second = started[0], ["sumo-gui", *loaded[0]]
    for args in (first, second):  # sumo-gui re-reads the network from the first path: the same fixed paths
        assert args[args.index("--net-file") + 1] == first[first.index("--net-file") + 1]
        assert args[args.index("--window-size") + 1] == "900,500"
        settings = Path(args[args.index("--gui-settings-file") + 1])
    net = Path(second[second.index("--net-file") + 1])
    assert net.read_text() == "net b" and "poiTextParam" in settings.read_text()
    gui.close()
    assert not net.exists()


class FakeTraci:
    """What the drawing asks of TraCI, recorded: vehicle colours, polygons, POIs, the view."""

    DEFAULT = (255, 255, 0, 255)

    def __init__(self):
        self.colors: dict[str, tuple] = {}
        self.shapes: dict[str, dict] = {}
        self.pois: dict[str, dict] = {}
        self.view = {"zoom": 100.0, "boundary": ((0.0, -300.0), (1600.0, 300.0)), "track": None}
        t = self
        self.vehicle = SimpleNamespace(
            setColor=lambda v, c: t.colors.__setitem__(v, tuple(c)),
            getColor=lambda v: t.colors.get(v, t.DEFAULT),
        )
        self.polygon = SimpleNamespace(
            add=self._add_shape,
            setShape=lambda n, s: t.shapes[n].__setitem__("shape", s),
            setColor=lambda n, c: t.shapes[n].__setitem__("color", c),
            remove=lambda n: t.shapes.pop(n),
        )
        self.poi = SimpleNamespace(
            add=lambda n, x, y, c, **kw: t.pois.__setitem__(n, {"xy": (x, y), "params": {}}),
            setPosition=lambda n, x, y: t.pois[n].__setitem__("xy", (x, y)),
            setParameter=lambda n, k, v: t.pois[n]["params"].__setitem__(k, v),
        )
        self.gui = SimpleNamespace(
            setSchema=lambda v, s: None,
            trackVehicle=lambda v, e: t.view.__setitem__("track", e),
            getBoundary=lambda v: t.view["boundary"],
            getZoom=lambda v: t.view["zoom"],
            setZoom=lambda v, z: t.view.__setitem__("zoom", z),
        )

    def _add_shape(self, name, shape, color, fill=False, layer=0, lineWidth=1):
        assert name not in self.shapes
        self.shapes[name] = {"shape": shape, "color": color, "fill": fill, "width": lineWidth}


def _view(road, perception, predicted, modes, k=0, lane=1, decided=True):
    """A step with the ego in lane 1, a leader ahead in lane 1 and a follower in lane 2 (both predicted
    when ``predicted``), the left lane chosen."""
    y1, y2 = float(road.lane_center(1)), float(road.lane_center(2))
    obs = Observation(
        ids=["veh_lead", "veh_foll"],
        lat=np.array([y1, y2]),
        lon=np.array([730.0, 680.0]),
        speed=np.array([20.0, 27.0]),
        length=np.array([5.0, 5.0]),
    )
    lead, foll = perception.vid("veh_lead"), perception.vid("veh_foll")
    nbrs = LaneNeighbours(
        lanes={-1: 0, 0: 1, 1: 2},
        leaders={-1: None, 0: Neighbour(lead, 730.0, y1, 20.0, 5.0, 25.0), 1: None},
        followers={-1: None, 0: None, 1: Neighbour(foll, 680.0, y2, 27.0, 5.0, 15.0)},
    )
    steps = np.arange(1, 51) * 0.1
    preds = {lead: np.column_stack([np.full(50, y1), 730.0 + 20.0 * steps])}
    if foll in predicted:
        preds[foll] = np.column_stack([np.full(50, y2), 680.0 + 27.0 * steps])
    mode_pts = np.stack(
        [np.column_stack([np.full(25, y1 + 0.5 * m), 730.0 + 40.0 * steps[1::2]]) for m in range(6)]
    )
    traj = np.zeros((51, 6))
    traj[:, State.x] = 700.0 + 25.0 * np.arange(51) * 0.1
    traj[:, State.y] = np.linspace(y1, y2, 51)
    driver = SimpleNamespace(
        last_predictions=preds,
        last_modes={lead: (mode_pts, np.array([0.05, 0.6, 0.1, 0.1, 0.1, 0.05]))} if modes else {},
        last_control=SimpleNamespace(trajectory=traj),
    )
    info = StepInfo(costs={-1: np.inf, 0: 0.32, 1: 0.07} if decided else StepInfo().costs, target_lane=2)
    y = float(road.lane_center(lane))
    return StepView(
        k=k,
        t=k * 0.1,
        policy="cslstm",
        x=700.0,
        y=y,
        yaw=0.0,
        speed=25.0,
        accel=0.0,
        lane=lane,
        obs=obs,
        widths=np.full(2, 1.8),
        perception=perception,
        nbrs=nbrs,
        info=info,
        driver=driver,
        step_ms=0.0,
    )


def test_the_drawing_follows_the_ego_and_shows_forecasts_modes_plan_and_costs():
    cfg = compose_config("evaluate")
    road = evaluation_road(cfg)
    p = gui_params(delay_ms=0.0)
    gui = SumoGui(p, road, ego_params(cfg))
    api = FakeTraci()
    env = SimpleNamespace(api=api)
    gui.start(env, "cslstm")
    assert api.view["track"] == "ego" and api.colors["ego"] == tuple(p.ego_color)
    assert api.view["zoom"] == pytest.approx(100.0 * 1600.0 / p.view_width_m)  # view_width_m across the view
    perception = Perception(instantiate(cfg.perception), road, 5.0)
    lead_id, foll_id = perception.vid("veh_lead"), perception.vid("veh_foll")
    gui.step(env, _view(road, perception, {lead_id, foll_id}, modes=True))
    assert api.colors["veh_lead"] == tuple(p.leader_color) and api.colors["veh_foll"] == tuple(
        p.predicted_color
    )
    lead_fc = api.shapes[f"{PREFIX}.forecast.veh_lead"]
    assert lead_fc["shape"][0] == pytest.approx((732.0, float(road.lane_center(1))))  # SUMO's (x, y)
    assert lead_fc["width"] == p.forecast_width_m and not lead_fc["fill"]
    modes = [n for n in api.shapes if n.startswith(f"{PREFIX}.forecast.veh_lead.mode")]
    assert sorted(modes) == [
        f"{PREFIX}.forecast.veh_lead.mode{m}" for m in (0, 2, 3, 4, 5)
    ]  # not mode 1: the forecast
    assert all(api.shapes[n]["width"] == p.mode_width_m for n in modes)
    assert f"{PREFIX}.forecast.veh_foll" in api.shapes
    plan = api.shapes[f"{PREFIX}.plan"]["shape"]
    assert len(plan) == 50 and plan[0] == pytest.approx((702.5, float(np.linspace(-4.8, -1.6, 51)[1])))
    labels = {n: poi["params"]["label"] for n, poi in api.pois.items()}
    assert labels[f"{PREFIX}.cost.left"] == ">> left: J = 0.070 (chosen)"
    assert labels[f"{PREFIX}.cost.keep"] == "keep: J = 0.320"
    assert labels[f"{PREFIX}.cost.right"] == "right: J = infeasible"
    assert labels[f"{PREFIX}.status"].startswith("cslstm: lane 1 -> 2")
    band = api.shapes[f"{PREFIX}.lane"]["shape"]
    assert band[0][1] == pytest.approx(float(road.lane_center(2)) - road.lane_width / 2)
    # Next step: the follower is no longer predicted: its own colour back, its forecast gone.
    gui.step(env, _view(road, perception, {lead_id}, modes=False, k=1))
    assert api.colors["veh_foll"] == FakeTraci.DEFAULT
    assert f"{PREFIX}.forecast.veh_foll" not in api.shapes
    assert not any(".mode" in n for n in api.shapes)
    # In the new lane before the next decision: the costs stay on the lanes they were computed for.
    gui.step(env, _view(road, perception, {lead_id}, modes=False, k=2, lane=2, decided=False))
    assert api.pois[f"{PREFIX}.cost.keep"]["xy"][1] == pytest.approx(float(road.lane_center(1)))
    assert api.pois[f"{PREFIX}.cost.left"]["params"]["label"] == ">> left: J = 0.070 (chosen)"
    assert api.pois[f"{PREFIX}.status"]["params"]["label"].startswith("cslstm: lane 2 -> 2")


def test_steps_are_paced_to_the_delay():
    gui = make_gui(delay_ms=40.0)
    t0 = time.perf_counter()
    for _ in range(6):
        gui._pace()
    assert time.perf_counter() - t0 >= 5 * 0.040
    gui.close()


# ------------------------------------------------------------------------------------- real sumo-gui
@pytest.fixture(scope="module")
def display():
    """A virtual X display (Xvfb) for sumo-gui; the tests that need it are skipped without it."""
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        pytest.skip("Xvfb is not installed (apt-get install xvfb): the real sumo-gui episodes are not run")
    r, w = os.pipe()
    proc = subprocess.Popen(
        [xvfb, "-displayfd", str(w), "-screen", "0", "1280x800x24", "-nolisten", "tcp", "-noreset"],
        pass_fds=(w,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(w)
    ready, _, _ = select.select([r], [], [], 30.0)
    number = os.read(r, 32).decode().strip() if ready else ""  # (r stays open: Xvfb may write it again)
    sock = Path(f"/tmp/.X11-unix/X{number}")
    for _ in range(100):  # until it accepts connections
        if proc.poll() is not None or not number:
            break
        try:
            with socket.socket(socket.AF_UNIX) as s:
                s.connect(str(sock))
            break
        except OSError:
            time.sleep(0.1)
    else:
        number = ""
    if proc.poll() is not None or not number:
        proc.kill()
        os.close(r)
        pytest.fail("Xvfb did not start a display within 30 s")
    yield f":{number}"
    proc.terminate()
    proc.wait(timeout=30)
    os.close(r)


def _colour_pixels(img: np.ndarray, rgba, tol: int = 40) -> int:
    return int(np.count_nonzero(np.all(np.abs(img[..., :3].astype(int) - np.array(rgba[:3])) < tol, axis=-1)))


def test_real_gui_episodes_play_in_one_window_and_draw_the_forecasts(display, tmp_path, monkeypatch):
    monkeypatch.setenv("DISPLAY", display)
    cfg = compose_config("evaluate", ["duration=4", f"checkpoint={CKPT}", "gui=true", "gui_delay_ms=0"])
    road = evaluation_road(cfg)
    ego = ego_params(cfg)
    params = instantiate(cfg.gui_view)
    gui = SumoGui(params, road, ego)
    shot = tmp_path / "cslstm.png"

    class Screenshot(EpisodeHook):
        def step(self, env, view):
            if view.policy == "cslstm" and view.k == 20:  # written at SUMO's next step
                env.api.gui.screenshot("View #0", str(shot))

    t0 = time.perf_counter()
    try:
        for policy in ("sumo", "cslstm"):
            setup = episode_setup(cfg, policy, "dense", 1001, duration=4.0)
            summary, trace = run_episode(setup, (Screenshot(),), gui)
            assert len(trace) == 40 and summary["collisions"] == 0, policy
    finally:
        gui.close()
    assert time.perf_counter() - t0 < 120.0
    from PIL import Image

    img = np.asarray(Image.open(shot).convert("RGB"))
    assert img.shape[0] > 200 and img.shape[1] > 600
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 20, "blank screenshot"
    assert _colour_pixels(img, params.ego_color) > 30, "no ego in the screenshot"
    assert _colour_pixels(img, params.plan_color) > 100, "no NMPC plan in the screenshot"
    drawn = _colour_pixels(img, params.leader_color) + _colour_pixels(img, params.predicted_color)
    assert drawn > 100, "no forecasts in the screenshot"


def test_evaluate_gui_true_runs_through_at_real_time(display, tmp_path):
    out = tmp_path / "ev"
    env = dict(os.environ, DISPLAY=display)
    cmd = [sys.executable, str(ROOT / "controller" / "evaluate.py"), "gui=true", "flows=[dense]"]
    cmd += [
        "duration=3",
        "policies=[frozen_time]",
        f"out_dir={out}",
        "progress=false",
        "hydra.launcher.n_jobs=1",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env, timeout=240)
    assert res.returncode == 0, res.stderr[-2000:]
    s = json.loads((out / "results.json").read_text())["summary"]["frozen_time"]
    assert s["episodes"] == 1 and s["collisions"] == 0
    assert s["realtime_factor"] <= 1.05  # paced to gui_delay_ms = 100 ms per 0.1 s step, warm-up included
