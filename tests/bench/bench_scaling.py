"""Benchmark: how the cost grows with traffic, with the number of predicted targets and with parallel jobs.

    python tests/bench/bench_scaling.py [--densities 800,1600,2400,3200] [--record-duration 200]
        [--targets 1,5,10,20] [--steps 100] [--n-jobs 1,2] [--eval-duration 20] [--eval-repeats 2]
        [--skip record,control,evaluation] [--out tests/bench/figures/scaling.png]

Three parts, each timed in one run (ratios in one run are what counts on a shared machine):

- ``record``: one flow of the recorder (``conf/flow/dense.yaml``'s vehicle types and depart rules) at each
  density (veh/h over the three lanes), ``--record-duration`` seconds after the 120 s warm-up: plain SUMO
  stepping of the same scenario (``datagen.simulate.record_flow(plain=True)``), the recording's simulation
  part, and the recording with its tables, split and writing, interleaved;
- ``control``: the controller's step (:class:`controller.loop.driver.MPCDriver` ``step``: prediction,
  Algorithm 1's decision, the NMPC) against the number of targets predicted per step, with frozen time
  and with the bundled CS-LSTM, on synthetic closed-loop-like scenes (vehicles on three lanes around the
  ego at constant speeds, moving on 0.1 s per step, the ego driven by its own plant). The driver asks for
  its leaders and the neighbour lanes' followers (up to 5); 1 target keeps the own lane's leader only,
  more than 5 add the nearest other vehicles of the scene to the same predictor call (what predicting
  more vehicles, e.g. for the predicted lanes, costs). Perception is SUMO's context subscription and
  does not depend on the targets: it is not in the step timed here. Also ``predict`` alone;
- ``evaluation``: ``controller/evaluate.py`` on short episodes (``--eval-flows`` x ``--eval-seeds``,
  ``--eval-duration`` seconds of ego driving, every policy) with ``hydra.launcher.n_jobs`` 1 and 2, each
  ``--eval-repeats`` times in the order 1, 2, 2, 1, ...: wall time of the whole run (Hydra, SUMO, report),
  episodes per minute, the CPU seconds of the run's processes per episode (``/proc``, polled), the largest
  peak RSS of any of them, and the load average before and after each run.

Prints one JSON object as its last line (with ``episodes_per_min_n_jobs_1``, ``episodes_per_min_n_jobs_2``,
``speedup_n_jobs_2`` and ``worker_peak_rss_mb`` at its top level) and writes a PNG of the three (``--out``).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

DEFAULT_OUT = ROOT / "tests" / "bench" / "figures" / "scaling.png"
EGO_X0_M = 1000.0
"""Where the ego starts (m), well inside the road."""
EGO_SPEED_MPS = 25.0
"""The ego's speed at the start (m/s), the traffic's (v_ref is 27 m/s)."""
SCENE_VEHICLES_MIN = 24
"""Vehicles around the ego in a synthetic scene (more when more targets are asked for)."""
SCENE_RANGE_M = 110.0
"""The synthetic vehicles lie within this distance (m) ahead of and behind the ego (the perception's range)."""
SCENE_AHEAD_M = 60.0
"""The nearest synthetic vehicle ahead starts this far (m) in front of the ego, in every lane: beyond the
NMPC's desired gap d0 + t_h u (45.5 m at v_ref), so that the step solves as in traffic, not from a cut-in."""
SCENE_BEHIND_M = 20.0
"""The nearest synthetic vehicle behind starts this far (m) behind the ego, in every lane."""
SCENE_LENGTH_M = 5.0
"""Length of every synthetic vehicle (m)."""
SCENE_SPEED_MPS = (23.5, 26.5)
"""Range of the synthetic vehicles' constant speeds (m/s), about the ego's, so the scene stays around it."""


def _ints(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v]


def _median_ms(samples: list[float]) -> float:
    return round(statistics.median(samples) * 1e3, 3)


# ------------------------------------------------------------------------------------ recording
def bench_record(densities: list[int], duration: float, repeats: int) -> list[dict]:
    from hydra import compose, initialize_config_dir

    from datagen.job import parse_job
    from datagen.simulate import record_flow
    from tests.bench.bench_record import time_recording

    tmp = Path(tempfile.mkdtemp(prefix="bench-scaling-"))
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = compose(
            "record",
            ["flows=[dense]", f"duration={duration}", "workers=1", "progress=false", f"out_dir={tmp / 'd'}"],
        )
    job = parse_job(cfg)
    warm = dict(road=job.road, seed=job.seed, duration=job.duration, warmup_time=job.warmup_time, min_lon=0.0)
    record_flow(job.flows[0], **warm, opts=job.sumo, perturbations=job.perturbations)  # untimed: loads libsumo
    out = []
    for vph in densities:
        flow = dataclasses.replace(job.flows[0], vehs_per_hour=float(vph))
        out.append({"vehs_per_hour": vph, **time_recording(job, cfg, flow, repeats)})
        print(f"record {vph} veh/h: {out[-1]}", file=sys.stderr)
    return out


# -------------------------------------------------------------------------------------- control
class _ScenePerception:
    """What :meth:`MPCDriver.step` asks of the perception: the scene and its members (the ego first)."""

    def __init__(self, scene) -> None:
        self._scene = scene

    def scene(self):
        return self._scene

    def scene_members(self):
        """ids, lanes, lat, lon, speed (not given: NaN), length, as ``Perception.scene_members``."""
        sc = self._scene
        n = len(sc.ids)
        length = sc.lengths if sc.lengths is not None else np.full(n, np.nan)
        now = sc.history[:, -1]
        return [int(v) for v in sc.ids], sc.lane, now[:, 0], now[:, 1], np.full(n, np.nan), length

    def member_widths(self):
        return np.full(len(self._scene.ids), np.nan)


class _MoreTargets:
    """A predictor that also predicts ``extra`` vehicles in the same call and hands back the asked ones."""

    def __init__(self, predictor, extra: list[int]) -> None:
        self.predictor, self.extra = predictor, extra
        self.horizon, self.dt, self.keep_modes = predictor.horizon, predictor.dt, False

    def predict(self, scene, targets):
        asked = [int(v) for v in targets]
        every = asked + [v for v in self.extra if v not in asked]
        res = self.predictor.predict(scene, np.array(every))
        res.positions = res.positions[: len(asked)]
        return res


class SyntheticTraffic:
    """Vehicles on the three lanes around the ego at constant speeds; the ego's history from its plant."""

    def __init__(self, rng: np.random.Generator, n: int, road, x0: float, history: int, dt: float) -> None:
        self.road, self.history, self.dt = road, history, dt
        self.ids = np.arange(2, n + 2)  # 1 is the ego
        per_lane = int(np.ceil(n / road.n_lanes))
        lanes = np.repeat(np.arange(road.n_lanes), per_lane)[:n]
        ahead = np.linspace(SCENE_AHEAD_M, SCENE_RANGE_M, (per_lane + 1) // 2)
        behind = -np.linspace(SCENE_BEHIND_M, SCENE_RANGE_M, per_lane // 2)
        offset = np.tile(np.r_[ahead, behind], road.n_lanes)[:n] + rng.uniform(-2.0, 2.0, n)
        self.x = x0 + offset
        self.y = np.asarray(road.lane_center(lanes), dtype=float)
        # One speed per lane: the vehicles of a lane keep their gaps (constant speeds, no car following).
        self.speed = rng.uniform(*SCENE_SPEED_MPS, road.n_lanes)[lanes]
        self.length = np.full(n, SCENE_LENGTH_M)
        self.ego_track: list[tuple[float, float]] = []

    def advance(self) -> None:
        self.x = self.x + self.speed * self.dt

    def scene(self, ego_X):
        from controller.loop.scene import PerceivedScene

        self.ego_track.append((float(ego_X[1]), float(ego_X[0])))
        back = np.arange(-self.history, 1) * self.dt
        others = np.stack(
            [np.broadcast_to(self.y[:, None], (len(self.x), len(back))), self.x[:, None] + self.speed[:, None] * back],
            axis=-1,
        )
        ego = np.full((1, self.history + 1, 2), np.nan)
        track = np.array(self.ego_track[-(self.history + 1) :])
        ego[0, -len(track) :] = track
        hist = np.concatenate([ego, others])
        ids = np.r_[1, self.ids]
        return PerceivedScene.from_histories(ids, hist, self.road, np.r_[SCENE_LENGTH_M, self.length])

    def _neighbour(self, i: int, gap: float):
        from controller.loop.perception import Neighbour

        return Neighbour(int(self.ids[i]), self.x[i], self.y[i], self.speed[i], self.length[i], gap)

    def neighbours(self, ego_X, ego_length: float, keep: int):
        """Leader and follower per lane offset, as the perception finds them; only the ``keep`` nearest of
        them (by gap) stay, the others are left out (a lane without them)."""
        from controller.loop.perception import LaneNeighbours

        lane = int(self.road.lane_of(ego_X[1]))
        nb = LaneNeighbours()
        found = []
        vehicle_lane = self.road.lane_of(self.y)
        for off in (-1, 0, 1):
            ln = lane + off
            if not self.road.has_lane(ln):
                continue
            nb.lanes[off] = ln
            nb.leaders[off] = nb.followers[off] = None
            here = np.flatnonzero(vehicle_lane == ln)
            ahead = here[self.x[here] > ego_X[0]]
            behind = here[self.x[here] <= ego_X[0]]
            if len(ahead):
                i = ahead[np.argmin(self.x[ahead])]
                gap = self.x[i] - self.length[i] - ego_X[0]
                found.append((gap, "leaders", off, self._neighbour(i, gap)))
            if len(behind) and off != 0:
                i = behind[np.argmax(self.x[behind])]
                gap = ego_X[0] - ego_length - self.x[i]
                found.append((gap, "followers", off, self._neighbour(i, gap)))
        found.sort(key=lambda f: (f[1] != "leaders" or f[2] != 0, f[0]))  # the own lane's leader first
        for _, kind, off, n in found[:keep]:
            getattr(nb, kind)[off] = n
        return nb


def bench_control(targets: list[int], steps: int, seed: int) -> dict:
    from hydra import compose, initialize_config_dir

    import controller.experiment.config as config
    from controller.mpc.vehicle import State

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = compose("evaluate", ["duration=60"])
    road = config.evaluation_road(cfg)
    history = int(cfg.perception.history_frames)
    out: dict[str, list[dict]] = {}
    for policy in ("frozen_time", "cslstm"):
        runs = []  # one closed-loop-like sequence per number of targets, stepped in turn (noise hits all alike)
        for n_targets in targets:
            driver = config.make_driver_factory(cfg, policy, road)()
            driver.baseline = None  # the record-only frozen-time scoring is not part of the controller's step
            rng = np.random.default_rng(seed)
            n_vehicles = max(SCENE_VEHICLES_MIN, n_targets + 4)
            traffic = SyntheticTraffic(rng, n_vehicles, road, EGO_X0_M, history, driver.dt)
            X0 = np.zeros(6)
            X0[State.x], X0[State.y], X0[State.u] = EGO_X0_M, float(road.lane_center(1)), EGO_SPEED_MPS
            driver.reset(X0)
            runs.append(dict(n=n_targets, driver=driver, base=driver.predictor, traffic=traffic, step=[],
                             predict=[], control=[], fallbacks=0, lane_changes=0))
        for _ in range(steps):
            for r in runs:
                driver, traffic = r["driver"], r["traffic"]
                nbrs = traffic.neighbours(driver.X, driver.ego.length, keep=min(r["n"], 5))
                wanted = {n.vid for n in [*nbrs.leaders.values(), *nbrs.followers.values()] if n is not None}
                scene = traffic.scene(driver.X)
                near = np.argsort(np.abs(scene.history[1:, -1, 1] - driver.X[State.x]))
                extra = [int(scene.ids[1 + i]) for i in near if int(scene.ids[1 + i]) not in wanted]
                extra = extra[: max(0, r["n"] - len(wanted))]
                driver.predictor = _MoreTargets(r["base"], extra)
                t0 = time.perf_counter()
                info = driver.step(_ScenePerception(scene), nbrs)
                r["step"].append(time.perf_counter() - t0)
                r["control"].append(driver.last_control.solve_ms * 1e-3)
                r["fallbacks"] += int(info.control_fallback) + int(info.decision_fallback)
                r["lane_changes"] += int(info.l_sw != 0)
                asked = np.array(sorted(wanted | set(extra)))
                t0 = time.perf_counter()
                r["base"].predict(scene, asked)
                r["predict"].append(time.perf_counter() - t0)
                traffic.advance()
        out[policy] = [
            {
                "targets": r["n"],
                "step_ms_median": _median_ms(r["step"]),
                "step_ms_p99": round(float(np.percentile(r["step"], 99)) * 1e3, 3),
                "predict_ms_median": _median_ms(r["predict"]),
                "control_ms_median": _median_ms(r["control"]),
                "fallbacks": r["fallbacks"],
                "lane_changes": r["lane_changes"],
                "scene_vehicles": len(r["traffic"].ids) + 1,
            }
            for r in runs
        ]
        print(f"control {policy}: {out[policy]}", file=sys.stderr)
    return out


# ----------------------------------------------------------------------------------- evaluation
class ProcessTree:
    """Polls ``/proc`` for a process and its descendants while it runs: the largest peak RSS (``VmHWM``)
    of any of them and each one's last CPU time, every ``POLL_S``."""

    POLL_S = 0.2
    """Seconds between polls (a process that ends between two loses at most this much of its CPU)."""

    def __init__(self, pid: int) -> None:
        self.pid, self.peak_rss_kb, self.cpu_s = pid, 0, {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()

    def _descendants(self) -> list[int]:
        found, todo = [], [self.pid]
        while todo:
            pid = todo.pop()
            found.append(pid)
            with contextlib.suppress(OSError):
                for task in os.listdir(f"/proc/{pid}/task"):
                    todo += [int(c) for c in Path(f"/proc/{pid}/task/{task}/children").read_text().split()]
        return found

    def _poll(self) -> None:
        tick = os.sysconf("SC_CLK_TCK")
        while not self._stop.is_set():
            for pid in self._descendants():
                with contextlib.suppress(OSError, ValueError, IndexError):
                    stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
                    self.cpu_s[pid] = (int(stat[11]) + int(stat[12])) / tick  # utime + stime
                    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                        if line.startswith("VmHWM:"):
                            self.peak_rss_kb = max(self.peak_rss_kb, int(line.split()[1]))
            self._stop.wait(self.POLL_S)


def eval_order(n_jobs: list[int], repeats: int) -> list[int]:
    """The runs' order: ``n_jobs`` forwards, then backwards, and so on (1, 2, 2, 1, ...), so that a load
    that rises or falls during the benchmark hits every setting alike."""
    return [j for r in range(repeats) for j in (n_jobs if r % 2 == 0 else n_jobs[::-1])]


def bench_evaluation(
    n_jobs: list[int], flows: list[str], seeds: list[int], duration: float, repeats: int
) -> list[dict]:
    """``controller/evaluate.py`` once per entry of :func:`eval_order`: wall time, episodes per minute,
    the CPU seconds of its processes (leader, workers, SUMO's tools) per episode, the largest peak RSS of
    any of them, and the 1-min load average before and after. ``episodes_per_min_cpu_bound``: the episodes
    over the CPU seconds of the leader plus those of its busiest other process (the leader works before
    and after the episodes, its workers in parallel meanwhile), what the run would take with every process
    on a core of its own: an estimate for an otherwise idle machine, not a measurement of one."""
    out = []
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    episodes = len(flows) * len(seeds)
    for jobs in eval_order(n_jobs, repeats):
        with tempfile.TemporaryDirectory(prefix="bench-scaling-eval-") as tmp:
            cmd = [
                sys.executable,
                str(ROOT / "controller" / "evaluate.py"),
                f"flows=[{','.join(flows)}]",
                f"seeds=[{','.join(map(str, seeds))}]",
                f"duration={duration}",
                f"out_dir={tmp}/run",
                "figures_dir=null",
                "progress=false",
                f"hydra.launcher.n_jobs={jobs}",
            ]
            load = os.getloadavg()[0]
            t0 = time.perf_counter()
            proc = subprocess.Popen(
                cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
            )
            tree = ProcessTree(proc.pid)
            _, stderr = proc.communicate()
            wall = time.perf_counter() - t0
            tree.stop()
            if proc.returncode != 0:
                tail = stderr.strip().splitlines()[-1:]
                raise RuntimeError(f"controller/evaluate.py with n_jobs={jobs} failed: {tail}")
        leader = tree.cpu_s.get(proc.pid, 0.0)
        busiest = max((c for pid, c in tree.cpu_s.items() if pid != proc.pid), default=0.0)
        out.append(
            {
                "n_jobs": jobs,
                "episodes": episodes,
                "wall_s": round(wall, 2),
                "episodes_per_min": round(episodes / wall * 60.0, 2),
                "cpu_s_per_episode": round(sum(tree.cpu_s.values()) / episodes, 2),
                "leader_cpu_s": round(leader, 2),
                "busiest_worker_cpu_s": round(busiest, 2),
                "episodes_per_min_cpu_bound": round(episodes / (leader + busiest) * 60.0, 2),
                "processes": len(tree.cpu_s),
                "peak_rss_mb": round(tree.peak_rss_kb / 1024, 1),
                "load_average_1min_before": round(load, 2),
                "load_average_1min_after": round(os.getloadavg()[0], 2),
            }
        )
        print(f"evaluation n_jobs={jobs}: {out[-1]}", file=sys.stderr)
    return out


def evaluation_summary(rows: list[dict]) -> dict:
    """Top-level keys of the JSON: ``episodes_per_min_n_jobs_<n>`` (over the runs of each ``n_jobs``: total
    episodes over total wall time) and ``episodes_per_min_cpu_bound_n_jobs_<n>`` (over their CPU-bound
    estimates' seconds), their ratios to ``n_jobs=1``, and the largest peak RSS of any process."""
    out: dict = {}
    for jobs in sorted({r["n_jobs"] for r in rows}):
        runs = [r for r in rows if r["n_jobs"] == jobs]
        out[f"episodes_per_min_n_jobs_{jobs}"] = round(
            sum(r["episodes"] for r in runs) / sum(r["wall_s"] for r in runs) * 60.0, 2
        )
    for jobs in sorted({r["n_jobs"] for r in rows}):
        runs = [r for r in rows if r["n_jobs"] == jobs and "episodes_per_min_cpu_bound" in r]
        if runs:
            cpu = sum(r["leader_cpu_s"] + r["busiest_worker_cpu_s"] for r in runs)
            out[f"episodes_per_min_cpu_bound_n_jobs_{jobs}"] = round(sum(r["episodes"] for r in runs) / cpu * 60.0, 2)
    base = out.get("episodes_per_min_n_jobs_1")
    for jobs in sorted({r["n_jobs"] for r in rows} - {1}):
        if base:
            out[f"speedup_n_jobs_{jobs}"] = round(out[f"episodes_per_min_n_jobs_{jobs}"] / base, 3)
        bound = out.get("episodes_per_min_cpu_bound_n_jobs_1")
        if bound and f"episodes_per_min_cpu_bound_n_jobs_{jobs}" in out:
            out[f"speedup_cpu_bound_n_jobs_{jobs}"] = round(out[f"episodes_per_min_cpu_bound_n_jobs_{jobs}"] / bound, 3)
    out["worker_peak_rss_mb"] = max(r["peak_rss_mb"] for r in rows)
    return out


# ------------------------------------------------------------------------------------------ plot
def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parts = [k for k in ("record", "control", "evaluation") if k in result]
    fig, axes = plt.subplots(1, len(parts), figsize=(4.2 * len(parts), 3.4), squeeze=False)
    for ax, part in zip(axes[0], parts, strict=True):
        if part == "record":
            rows = result["record"]
            x = [r["vehs_per_hour"] for r in rows]
            for key, label in (("plain_sumo_s", "plain SUMO"), ("record_sim_s", "recording (simulation)"),
                               ("record_total_s", "recording + tables + write")):
                ax.plot(x, [r[key] for r in rows], "o-", label=label)
            ax.set(xlabel="traffic flow (veh/h)", ylabel="wall time (s)",
                   title=f"recording {result['config']['record_duration_s']:.0f} s")
        elif part == "control":
            for (policy, rows), color in zip(result["control"].items(), ("tab:blue", "tab:red"), strict=True):
                x = [r["targets"] for r in rows]
                ax.plot(x, [r["step_ms_median"] for r in rows], "o-", color=color, label=f"{policy}: step")
                ax.plot(x, [r["predict_ms_median"] for r in rows], "x--", color=color, label=f"{policy}: predict")
            ax.set(xlabel="predicted targets per step", ylabel="median (ms)", title="controller step")
        else:
            jobs = sorted({r["n_jobs"] for r in result["evaluation"]})
            ax.bar([str(j) for j in jobs], [result[f"episodes_per_min_n_jobs_{j}"] for j in jobs])
            ax.set(xlabel="hydra.launcher.n_jobs", ylabel="episodes per minute",
                   title=f"evaluation ({result['config']['eval_duration_s']:.0f} s episodes)")
        if part != "evaluation":
            ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--densities", type=_ints, default=[800, 1600, 2400, 3200], help="veh/h, comma-separated")
    ap.add_argument("--record-duration", type=float, default=200.0, help="s recorded per density")
    ap.add_argument("--record-repeats", type=int, default=2)
    ap.add_argument("--targets", type=_ints, default=[1, 5, 10, 20])
    ap.add_argument("--steps", type=int, default=100, help="controller steps per (predictor, targets)")
    ap.add_argument("--n-jobs", type=_ints, default=[1, 2])
    ap.add_argument("--eval-flows", default="light,dense")
    ap.add_argument("--eval-seeds", type=_ints, default=[1001, 1002])
    ap.add_argument("--eval-duration", type=float, default=20.0, help="s of ego driving per episode")
    ap.add_argument("--eval-repeats", type=int, default=2, help="runs of each n_jobs, in 1,2,2,1 order")
    ap.add_argument("--skip", default="", help="parts to leave out: record,control,evaluation")
    ap.add_argument("--seed", type=int, default=0, help="of the synthetic scenes")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="the PNG")
    args = ap.parse_args()
    skip = {s for s in args.skip.split(",") if s}
    unknown = skip - {"record", "control", "evaluation"}
    if unknown:
        sys.exit(f"--skip: unknown part(s) {sorted(unknown)}; use record, control, evaluation")
    result: dict = {
        "config": {
            "record_duration_s": args.record_duration,
            "record_repeats": args.record_repeats,
            "control_steps": args.steps,
            "eval_duration_s": args.eval_duration,
            "eval_episodes": f"{args.eval_flows} x {args.eval_seeds}",
            "eval_repeats": args.eval_repeats,
            "cpus": os.cpu_count(),
            "load_average_1min_start": round(os.getloadavg()[0], 2),
        }
    }
    if "record" not in skip:
        result["record"] = bench_record(args.densities, args.record_duration, args.record_repeats)
    if "control" not in skip:  # before the evaluation: it compiles the NMPC into its cache if needed
        result["control"] = bench_control(args.targets, args.steps, args.seed)
    if "evaluation" not in skip:
        result["evaluation"] = bench_evaluation(
            args.n_jobs, args.eval_flows.split(","), args.eval_seeds, args.eval_duration, args.eval_repeats
        )
        result.update(evaluation_summary(result["evaluation"]))
    result["config"]["load_average_1min_end"] = round(os.getloadavg()[0], 2)  # the machine's other work
    plot(result, args.out)
    result["figure"] = str(args.out.relative_to(ROOT) if args.out.is_relative_to(ROOT) else args.out)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
