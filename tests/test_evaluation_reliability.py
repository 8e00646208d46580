"""The evaluation's folder, checkpoint and command-line checks (docs/reliability.md, Output folders): it removes only
what a run of the project wrote, a live run is known without its lock file, ``dataset_out`` keeps every
episode, a linked dataset folder is written through, every number a checkpoint gives the loop is
checked, the checkpoint is part of the run's identity, too many prediction fallbacks fail the episode,
and bad command-line values are one line. In-process calls, except one command-line test of Ctrl-C."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
from conftest import ROOT, compose_config
from omegaconf import OmegaConf

import controller.experiment.config as config
from controller.experiment.config import EvaluationError, check_dataset_out, launcher_jobs, validate
from controller.experiment.dataset import perceived_path
from controller.experiment.run import (
    LOCK_FILE,
    RUN_FILE,
    RunError,
    config_digest,
    finish_run,
    process_start,
    read_run,
    start_run,
)
from controller.loop.fallbacks import FallbackLimit, FallbackWatch, PredictionFallbackError
from cslstm import export as ex
from datagen import writer
from datagen.dataset import META_FILE

CKPT = ROOT / "checkpoints" / "cslstm.pt"
SUMO_ONLY = ["policies=[sumo]", "flows=[dense]", "seeds=[1001]", "progress=false"]


def cfg_for(out: Path, *overrides: str):
    return compose_config("evaluate", [f"out_dir={out}", *SUMO_ONLY, *overrides])


def one_line(exc: pytest.ExceptionInfo, message: str) -> None:
    assert "\n" not in str(exc.value) and message in str(exc.value), str(exc.value)


def started(out: Path, *overrides: str):
    """A run started and ended in ``out`` (no episode run), as the callback does it."""
    cfg = cfg_for(out, *overrides)
    run, lock, notes = start_run(cfg, ["dense_s1001"])
    finish_run(out, run, lock)
    return run, notes


# ----------------------------------------------------------------------- only the run's own files
def test_a_folder_no_run_wrote_is_refused_and_left_as_it_is(tmp_path):
    out = tmp_path / "mine"
    (out / "traces").mkdir(parents=True)
    user = {"results.json": "{}", "traces/measurements.csv": "t,x\n", "figure.png": "png"}
    for name, text in user.items():
        (out / name).write_text(text)
    with pytest.raises(RunError) as e:
        start_run(cfg_for(out), ["dense_s1001"])
    one_line(e, f"out_dir '{out}' holds files no evaluation run wrote (figure.png, results.json, traces)")
    assert {n: (out / n).read_text() for n in user} == user and not (out / RUN_FILE).exists()


def test_the_committed_figures_folder_is_refused(tmp_path):
    figures = ROOT / "controller" / "figures"
    before = {p.name: p.stat().st_mtime_ns for p in figures.iterdir()}
    with pytest.raises(RunError, match="holds files no evaluation run wrote"):
        start_run(cfg_for(figures), ["dense_s1001"])
    assert {p.name: p.stat().st_mtime_ns for p in figures.iterdir()} == before


def test_a_new_run_removes_its_predecessors_files_and_refuses_anything_else(tmp_path):
    out = tmp_path / "ev"
    run, _ = started(out)
    for rel in ("episodes/dense_s1001.json", "traces/dense_s1001.csv", "results.json", "traces.csv"):
        (out / rel).parent.mkdir(exist_ok=True)
        (out / rel).write_text("{}")
    (out / "traces" / ".dense_s1001.csv.abcd1234").write_text("a killed atomic write")
    _, notes = started(out)
    assert "removed 5 file(s) of earlier runs" in " ".join(notes)
    assert sorted(p.name for p in out.rglob("*") if p.is_file()) == [LOCK_FILE, RUN_FILE]
    (out / "traces" / "measurements.csv").write_text("the user's")  # beside a run's folder
    with pytest.raises(RunError, match=r"holds files no evaluation run wrote \(traces/measurements.csv\)"):
        start_run(cfg_for(out), ["dense_s1001"])
    assert (out / "traces" / "measurements.csv").read_text() == "the user's"


def test_a_report_file_changed_after_its_run_ended_is_not_the_runs_any_more(tmp_path):
    out = tmp_path / "ev"
    cfg = cfg_for(out)
    run, lock, _ = start_run(cfg, ["dense_s1001"])
    (out / "results.json").write_text('{"written": "by the run"}')
    finish_run(out, run, lock)
    assert "results.json" in read_run(out).outputs
    (out / "results.json").write_text('{"edited": "by the user"}')
    with pytest.raises(RunError, match=r"results.json \(changed since the run wrote it\)"):
        start_run(cfg, ["dense_s1001"])
    assert json.loads((out / "results.json").read_text()) == {"edited": "by the user"}


def test_a_live_run_is_refused_after_its_lock_file_was_deleted(tmp_path):
    out = tmp_path / "ev"
    run, _ = started(out)
    leader = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        d = json.loads((out / RUN_FILE).read_text())
        (out / RUN_FILE).write_text(json.dumps(d | {"pid": leader.pid, "pid_start": process_start(leader.pid)}))
        (out / LOCK_FILE).unlink()
        with pytest.raises(RunError) as e:
            start_run(cfg_for(out), ["dense_s1001"])
        one_line(e, f"is in use by another run (run {run.run_id[:8]}, pid {leader.pid}")
        assert read_run(out).pid == leader.pid  # the live run's identity stays
        # the same pid with another start time is a later process, not the run's leader
        (out / RUN_FILE).write_text(json.dumps(d | {"pid": leader.pid, "pid_start": 1}))
        started(out)
    finally:
        leader.kill()
        leader.wait()


# ----------------------------------------------------------------------------------- dataset_out
def test_perceived_tracks_are_named_after_the_whole_episode_and_kept_on_resume(tmp_path):
    a = perceived_path(tmp_path, "dense", 7, "cslstm", "cut_in")
    b = perceived_path(tmp_path, "dense", 7, "cslstm", "leader_brake")
    assert a != b and a.name == "cut_in_dense_s7_cslstm.npz"
    assert perceived_path(tmp_path, "dense", 7, "cslstm").name == "dense_s7_cslstm.npz"
    out = tmp_path / "ev"
    cfg = cfg_for(out, "resume=true")
    run, lock, _ = start_run(cfg, ["cut_in_dense_s7"])
    finish_run(out, run, lock)
    record = {"run_id": run.run_id, "config_digest": run.config_digest, "policies": {"sumo": {}}}
    (out / "episodes").mkdir()
    (out / "episodes" / "cut_in_dense_s7.json").write_text(json.dumps(record))
    track = perceived_path(out, "dense", 7, "sumo", "cut_in")
    track.parent.mkdir()
    track.write_bytes(b"npz")
    start_run(cfg, ["cut_in_dense_s7"])[1].release()
    assert track.read_bytes() == b"npz"


def test_dataset_out_apart_from_out_dir_and_never_another_runs_dataset(tmp_path):
    out, data = tmp_path / "ev", tmp_path / "data"
    for bad in (out, out / "data"):
        with pytest.raises(EvaluationError) as e:
            check_dataset_out(cfg_for(out, f"dataset_out={bad}"))
        one_line(e, "overlap (the same folder, or one inside the other): choose a dataset_out= outside out_dir")
    with pytest.raises(EvaluationError, match="overlap"):
        check_dataset_out(cfg_for(out / "inner", f"dataset_out={out}"))
    data.mkdir()
    (data / META_FILE).write_text(json.dumps({"out_dir": str((tmp_path / "other").resolve())}))
    with pytest.raises(EvaluationError) as e:
        check_dataset_out(cfg_for(out, f"dataset_out={data}"))
    one_line(e, f"holds a dataset that the evaluation into '{(tmp_path / 'other').resolve()}' wrote")
    (data / META_FILE).write_text(json.dumps({"out_dir": str(out.resolve())}))  # this out_dir's: replaced
    check_dataset_out(cfg_for(out, f"dataset_out={data}"))


def test_a_linked_dataset_folder_is_written_through_and_stays_a_link(tmp_path):
    target = tmp_path / "store" / "sumo"
    target.mkdir(parents=True)
    (target / META_FILE).write_text("{}")
    link = tmp_path / "sumo"
    link.symlink_to(target, target_is_directory=True)
    meta = writer.write_dataset(link, "npz", {}, {"source": "test"})
    assert link.is_symlink() and link.resolve() == target.resolve()
    assert json.loads((target / META_FILE).read_text())["digest"] == meta["digest"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["store", "sumo"]
    assert sorted(p.name for p in target.parent.iterdir()) == ["sumo"]  # no stage, nothing moved aside


# ------------------------------------------------------------------------------- the checkpoint
def _with_sidecar(tmp_path: Path, **changes) -> Path:
    """A copy of the bundled checkpoint whose embedded sidecar (and its copy) has ``changes``."""
    model, side = ex.load(CKPT)
    for dotted, value in changes.items():
        node = side
        *path, last = dotted.split("__")
        for k in path:
            node = node[k]
        node[last] = value
    out = tmp_path / "cslstm.pt"
    ex.save_with_sidecar(model, out, side)
    return out


NAN = float("nan")


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"calibration__cslstm__lat": [NAN] * 25}, "calibration.cslstm.lat holds nan"),
        ({"calibration__frozen_time__lon": [-30.0] * 25}, "calibration.frozen_time.lon holds -30.0"),
        ({"calibration__frames": [2, 4]}, "calibration.cslstm.lat is not a list of 2 RMSE"),
        ({"min_history": 1000}, "min_history is 1000, not a whole number of frames from 0 to t_h=30"),
        ({"last_step": 0}, "last_step is 0"),
        ({"grid__cell_length": -4.5}, "grid.cell_length is -4.5"),
        ({"normalisation__input_scale": [0.0, 68.7]}, "normalisation.input_scale is [0.0, 68.7]"),
        ({"frame_rate_hz": math.inf}, "frame_rate_hz is inf"),
    ],
)
def test_every_number_a_checkpoint_gives_the_loop_is_checked_at_load(tmp_path, changes, message):
    ckpt = _with_sidecar(tmp_path, **changes)
    with pytest.raises(ex.CheckpointError) as e:
        ex.load(ckpt)
    one_line(e, f"checkpoint '{ckpt}': its sidecar's {message}")
    with pytest.raises(EvaluationError, match="its sidecar's"):  # the evaluation refuses it before SUMO
        validate(cfg_for(tmp_path / "ev", f"checkpoint={ckpt}", "policies=[sumo,frozen_time]"))


def test_the_checkpoint_is_part_of_every_using_policys_run_identity(tmp_path):
    ckpt = tmp_path / "cslstm.pt"
    ckpt.write_bytes(CKPT.read_bytes())
    (tmp_path / "cslstm.json").write_bytes(CKPT.with_suffix(".json").read_bytes())
    frozen = cfg_for(tmp_path / "ev", f"checkpoint={ckpt}", "policies=[sumo,frozen_time]")
    base = config_digest(frozen)
    ckpt.write_bytes(CKPT.read_bytes() + b"retrained")  # frozen time's margins come from this file
    assert config_digest(frozen) != base
    assert config_digest(cfg_for(tmp_path / "ev", f"checkpoint={ckpt}")) != config_digest(
        cfg_for(tmp_path / "ev", f"checkpoint={CKPT}")
    )


def test_a_job_reads_the_bytes_its_run_recorded_and_refuses_others(tmp_path):
    ckpt = tmp_path / "cslstm.pt"
    ckpt.write_bytes(CKPT.read_bytes())
    (tmp_path / "cslstm.json").write_bytes(CKPT.with_suffix(".json").read_bytes())
    out = tmp_path / "ev"
    cfg = cfg_for(out, f"checkpoint={ckpt}", "policies=[frozen_time,cslstm]")
    run, lock, _ = start_run(cfg, ["dense_s1001"])
    lock.release()
    assert run.checkpoints == {str(ckpt): ex.file_sha256(CKPT)}
    assert config.make_predictor(cfg, "cslstm", run.checkpoints).meta["t_h"] == 30
    model, side = ex.load(ckpt)
    ex.save_with_sidecar(model, ckpt, side | {"calibration": None})  # an export written during the run
    for policy in ("cslstm", "frozen_time"):
        with pytest.raises(ValueError) as e:
            config.make_predictor(cfg, policy, run.checkpoints).calibrated()
        one_line(e, f"checkpoint '{ckpt}' changed since the run started")


def test_too_many_prediction_fallbacks_fail_the_episode_in_one_line():
    watch = FallbackWatch(FallbackLimit(max_share=0.2, min_predictions=10))
    watch.start(None, "cslstm")

    def steps(n, predicted, fell_back):
        for _ in range(n):
            info = SimpleNamespace(predictions=predicted, prediction_fallbacks=fell_back)
            watch.step(None, SimpleNamespace(driver=object(), info=info))

    steps(1, 4, 4)
    watch.check()  # 4 predictions: too few to judge
    steps(9, 4, 0)
    watch.check()  # 4 of 40
    assert watch.share == pytest.approx(0.1)
    steps(5, 4, 4)
    with pytest.raises(PredictionFallbackError) as e:
        watch.check()
    one_line(e, "cslstm: 24 of 60 predictions (40%) fell back to frozen time, above prediction_fallbacks.max_share=0.2")
    watch.start(None, "sumo")
    watch.step(None, SimpleNamespace(driver=None, info=None))  # the sumo policy predicts nothing
    watch.check()
    with pytest.raises(ValueError, match="max_share must be from 0 to 1"):
        FallbackLimit(max_share=1.5, min_predictions=0)


# ------------------------------------------------------------------------- one-line config errors
@pytest.mark.parametrize(
    "override, message",
    [
        ("resume=no", "resume must be true or false, got 'no': e.g. resume=true"),
        ("resume=maybe", "resume must be true or false, got 'maybe'"),
        ("seeds=1001", "seeds must be a list, got seeds=1001: write seeds=[1001]"),
        ("flows=dense", "flows must be a list, got flows=dense: write flows=[dense]"),
        ("duration=1e9", "duration=1000000000.0 s is longer than evaluation.max_duration_s=3600 s"),
        ("prediction_fallbacks.max_share=-1", "prediction_fallbacks.max_share must be from 0 to 1, got -1"),
    ],
)
def test_bad_values_are_one_line_before_sumo_starts(tmp_path, override, message):
    cfg = compose_config("evaluate", [f"out_dir={tmp_path / 'ev'}", "progress=false", override])
    with pytest.raises(EvaluationError) as e:
        validate(cfg)
    one_line(e, message)
    assert not (tmp_path / "ev").exists()


def test_n_jobs_is_a_whole_number_and_capped_at_the_episodes():
    def jobs(n, episodes):
        return launcher_jobs(OmegaConf.create({"hydra": {"launcher": {"n_jobs": n}}}), episodes)

    for bad in (0, -3, 1.5, True):
        with pytest.raises(EvaluationError) as e:
            jobs(bad, 4)
        one_line(e, f"hydra.launcher.n_jobs must be a whole number of parallel episodes >= 1, got {bad}")
    assert jobs(2, 4) == (2, None)
    assert jobs(200, 1) == (1, "hydra.launcher.n_jobs=200: 1 episode(s), so 1 worker(s)")
    assert launcher_jobs(OmegaConf.create({"hydra": {"launcher": {"_target_": "ray"}}}), 3) == (0, None)


def test_ctrl_c_is_one_line_saying_what_was_kept(tmp_path):
    out = tmp_path / "ev"
    leader = subprocess.Popen(
        [
            *(sys.executable, str(ROOT / "controller" / "evaluate.py"), f"out_dir={out}", "duration=6"),
            *("seeds=[1001,1002,1003]", "flows=[dense]", "policies=[sumo]", "progress=false"),
        ],
        cwd=ROOT,
        start_new_session=True,  # its own process group, as a terminal's foreground job
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 240
    while not list((out / "episodes").glob("*.json")) and time.monotonic() < deadline and leader.poll() is None:
        time.sleep(0.1)
    os.killpg(leader.pid, signal.SIGINT)  # Ctrl-C: the whole foreground group
    stdout, stderr = leader.communicate(timeout=60)
    lines = stderr.strip().splitlines()
    assert leader.returncode != 0 and len(lines) == 1, stderr[-3000:]
    assert lines[0].startswith("interrupted; ") and f"of 3 episode(s) finished and kept in {out}" in lines[0]
    assert 1 <= int(lines[0].split()[1]) <= 2 and read_run(out).attempt == 1


# -------------------------------------------------------------------------- the NMPC's compile cache
def _double(cache: Path):
    import casadi as ca

    from controller.mpc.codegen import compiled_functions

    x = ca.SX.sym("x")
    so = compiled_functions("t_double", [ca.Function("twice", [x], [2 * x])], "gcc", ["-O0"], str(cache))
    assert so is not None
    return Path(so), float(ca.external("twice", so)(3.0))


def test_a_bad_cache_entry_is_compiled_anew_and_stale_temporaries_go(tmp_path):
    from controller.mpc.codegen import record_path

    cache = tmp_path / "cache"
    so, value = _double(cache)
    assert value == 6.0 and json.loads(record_path(so).read_text())["size"] == so.stat().st_size
    whole = so.read_bytes()
    so.write_bytes(whole[: len(whole) // 3])  # truncated: loading it would crash the worker (SIGBUS)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)
    (cache / f".gen-{pid}-abcd").mkdir()
    (cache / f".gen-{pid}-abcd" / "t_double.c").write_text("left by a killed compile")
    (cache / f"{so.name}.{pid}.tmp").write_bytes(b"half")
    (cache / f"{so.name}.{os.getpid()}.tmp.keep").write_bytes(b"not a temporary of ours")
    again, value = _double(cache)
    assert again == so and value == 6.0 and so.read_bytes() == whole
    assert sorted(p.name for p in cache.iterdir()) == sorted(
        [so.name, record_path(so).name, f"{so.name}.{os.getpid()}.tmp.keep"]
    )


def test_the_compiler_dies_with_the_process_that_started_it(tmp_path):
    starter = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import subprocess, sys\n"
            "from controller.mpc.codegen import _die_with_parent\n"
            "p = subprocess.Popen(['sleep', '60'], preexec_fn=_die_with_parent)\n"
            "print(p.pid, flush=True)\n"
            "sys.stdin.read()\n",
        ],
        cwd=ROOT,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    compiler = int(starter.stdout.readline())
    starter.kill()  # SIGKILL: no cleanup of its own runs
    starter.wait()
    deadline = time.monotonic() + 5
    while process_start(compiler) is not None and time.monotonic() < deadline:
        time.sleep(0.05)
    state = Path(f"/proc/{compiler}/stat").read_text().split()[2] if Path(f"/proc/{compiler}").exists() else "gone"
    assert state in ("gone", "Z"), state
