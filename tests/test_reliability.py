"""Output folders that can be trusted after kills, reruns and concurrent runs (docs/reliability.md, Output folders):
workers end with their leader, one run per evaluation folder, resume, run identity in every episode file,
the recorder's folder handling and staging, and bad values refused in one line."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import ROOT, compose_config

from controller.experiment.report import aggregate
from controller.experiment.run import RUN_FILE, read_run
from cslstm import export as ex
from cslstm.model import CSLSTM
from datagen import writer
from datagen.dataset import load_split
from datagen.files import clean_stale_stages, replace_dir
from datagen.job import ConfigError, RecordError, record

EVALUATE = str(ROOT / "controller" / "evaluate.py")
RECORD = str(ROOT / "datagen" / "record.py")
CKPT = ROOT / "checkpoints" / "cslstm.pt"
SHORT = ["duration=8", "policies=[sumo]", "progress=false", "hydra.launcher.n_jobs=1"]
"""A few seconds per episode: SUMO's own driver only, one job at a time."""


def evaluate(out: Path, *overrides: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, EVALUATE, f"out_dir={out}", *overrides],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def one_line_error(res: subprocess.CompletedProcess, message: str) -> None:
    lines = res.stderr.strip().splitlines()
    assert res.returncode != 0 and len(lines) == 1 and message in lines[0], res.stderr[-3000:]


def group_members(pgid: int) -> list[tuple[int, str]]:
    """Live (not zombie) processes of process group ``pgid``, with their command lines, from /proc."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            fields = stat[stat.rindex(")") + 2 :].split()  # state, ppid, pgrp, ...
            if int(fields[2]) == pgid and fields[0] != "Z":
                out.append((int(d.name), (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()))
        except (OSError, ValueError):
            continue
    return out


def wait_for(predicate, timeout: float, step: float = 0.1):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(step)
    return predicate()


def kill_leader_and_wait_for_group(leader: subprocess.Popen, within_s: float) -> list:
    """SIGKILL the leader only (its workers get nothing) and wait until its session is empty."""
    os.kill(leader.pid, signal.SIGKILL)
    leader.wait()
    left = wait_for(lambda: not group_members(leader.pid), within_s)
    rest = group_members(leader.pid)
    for pid, _ in rest:  # do not leave them running if the test fails
        os.kill(pid, signal.SIGKILL)
    assert left, f"still running {within_s} s after the leader was killed: {rest}"
    return rest


# --------------------------------------------------------------------------------- the evaluation
def test_a_killed_evaluation_leaves_no_process_and_holds_its_folder_only_while_alive(tmp_path):
    out = tmp_path / "ev"
    log = open(tmp_path / "a.log", "w")
    a = subprocess.Popen(
        [sys.executable, EVALUATE, f"out_dir={out}", "flows=[dense,light]", "duration=300"]
        + ["policies=[frozen_time]", "progress=false", "hydra.launcher.n_jobs=2"],
        cwd=ROOT,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        workers = wait_for(
            lambda: len([p for p, cmd in group_members(a.pid) if "LokyProcess" in cmd]) == 2, 120
        )
        assert workers, (tmp_path / "a.log").read_text()[-3000:]
        run_a = read_run(out)
        assert run_a is not None and run_a.pid == a.pid
        # a second run into the folder in use is refused in one line, and touches nothing
        b = evaluate(out, "flows=[medium]", *SHORT)
        one_line_error(b, f"out_dir '{out}' is in use by another run (run {run_a.run_id[:8]}, pid {a.pid}")
        assert read_run(out) == run_a
        time.sleep(2.0)  # the workers are inside their episodes now
    finally:
        kill_leader_and_wait_for_group(a, within_s=3.0)
    # the folder is free again; the new run's results hold its own episode only, also a while later
    c = evaluate(out, "flows=[medium]", *SHORT)
    assert c.returncode == 0, c.stderr[-3000:]
    time.sleep(1.0)
    run_c = read_run(out)
    results = json.loads((out / "results.json").read_text())
    assert run_c.run_id != run_a.run_id and results["run"]["run_id"] == run_c.run_id
    assert [(e["flow"], e["run_id"]) for e in results["episodes"]] == [("medium", run_c.run_id)]
    assert sorted(p.name for p in (out / "episodes").iterdir()) == ["medium_s1001.json"]


def test_a_rerun_never_pools_another_runs_episodes(tmp_path):
    out = tmp_path / "ev"
    first = evaluate(out, "flows=[medium,light]", *SHORT)
    assert first.returncode == 0, first.stderr[-3000:]
    assert len(json.loads((out / "results.json").read_text())["episodes"]) == 2
    second = evaluate(out, "flows=[light]", *SHORT)
    assert second.returncode == 0, second.stderr[-3000:]
    run = read_run(out)
    results = json.loads((out / "results.json").read_text())
    assert [e["flow"] for e in results["episodes"]] == ["light"] and results["missing"] == []
    assert all(
        e["run_id"] == run.run_id and e["config_digest"] == run.config_digest for e in results["episodes"]
    )
    assert sorted(p.name for p in (out / "episodes").iterdir()) == ["light_s1001.json"]
    assert sorted(p.name for p in (out / "traces").iterdir()) == ["light_s1001.csv"]
    traces = np.genfromtxt(out / "traces.csv", delimiter=",", names=True, dtype=None, encoding=None)
    assert set(traces["episode"]) == {"light_s1001"}
    assert (out / "fig5_velocity.png").exists()
    # an episode file of another run (what a job that outlived its leader would leave) is left out
    stray = json.loads((out / "episodes" / "light_s1001.json").read_text())
    stray |= {"flow": "dense", "run_id": "another-run"}
    (out / "episodes" / "dense_s1001.json").write_text(json.dumps(stray))
    again = aggregate(out, ["sumo"], plots=False, quiet=True)
    assert [e["flow"] for e in again["episodes"]] == ["light"] and again["left_out"] == ["dense_s1001.json"]
    # a trace that its record does not describe (another run's, or half a rewrite) is left out too
    (out / "traces" / "light_s1001.csv").write_text("policy,t\nsumo,0\n")
    assert aggregate(out, ["sumo"], plots=False, quiet=True)["summary"]["sumo"]["episodes"] == 1
    assert not (out / "traces.csv").exists()


def test_resume_skips_the_finished_episodes_of_the_same_config_only(tmp_path):
    out = tmp_path / "ev"
    first = evaluate(out, "flows=[medium,light]", *SHORT)
    assert first.returncode == 0, first.stderr[-3000:]
    run1 = read_run(out)
    kept = (out / "episodes" / "medium_s1001.json").read_bytes()
    (out / "episodes" / "light_s1001.json").unlink()  # as if killed before this episode was done
    res = evaluate(out, "flows=[medium,light]", *SHORT, "resume=true", "progress=true")
    assert res.returncode == 0, res.stderr[-3000:]
    assert "medium_s1001: finished earlier in this run, skipped" in res.stdout
    assert "light_s1001: finished earlier" not in res.stdout
    run2 = read_run(out)
    assert (run2.run_id, run2.attempt) == (run1.run_id, 2)
    assert (out / "episodes" / "medium_s1001.json").read_bytes() == kept
    results = json.loads((out / "results.json").read_text())
    assert sorted(e["flow"] for e in results["episodes"]) == ["light", "medium"]
    # another config (here: another duration) is not a continuation of that run
    other = evaluate(out, "flows=[medium,light]", *SHORT, "duration=9", "resume=true")
    one_line_error(other, f"resume=true: out_dir '{out}' holds run {run1.run_id[:8]} of another config")
    assert read_run(out) == run2


def test_a_run_whose_every_episode_failed_exits_non_zero(tmp_path):
    out = tmp_path / "ev"
    res = evaluate(out, "flows=[medium]", *SHORT, "sumo.extra_args=[--no-such-sumo-option]")
    last = res.stderr.strip().splitlines()[-1]  # SUMO prints its own complaint before
    assert res.returncode != 0 and last.startswith("error: every episode failed (1 failure(s), listed in"), (
        last
    )
    assert "TraCIException: Could not parse commandline options" in last
    results = json.loads((out / "results.json").read_text())
    assert results["summary"]["sumo"] is None and results["failed"][0]["policy"] == "sumo"
    assert read_run(out) is not None


def test_a_full_disk_under_the_evaluation_is_one_line(full_disk):
    out = full_disk / "ev"  # 64 KiB: the episode fits, the report's plots do not
    res = evaluate(out, "flows=[medium]", *SHORT)
    one_line_error(res, f"error: writing the report into '{out}' failed (No space left on device)")


def _model_of_another_grid(path: Path, cells: int, claimed_cells: int) -> Path:
    """A TorchScript CS-LSTM of ``cells`` grid cells whose embedded sidecar claims ``claimed_cells``."""
    side = json.loads(CKPT.with_suffix(".json").read_text())
    side["grid"]["cells"] = side["model"]["cells"] = claimed_cells
    net = CSLSTM(cells=cells, hist_len=16, fut_len=25, d_s=2)
    torch.jit.save(ex.script(net), str(path), _extra_files={ex.EMBEDDED_SIDECAR: json.dumps(side)})
    return path


@pytest.mark.parametrize("case", ["model of another grid", "readable copy edited"])
def test_a_grid_mismatched_model_is_refused_before_sumo_starts(tmp_path, case):
    if case == "model of another grid":  # a 25-cell model presented as a 49-cell one
        ckpt = _model_of_another_grid(tmp_path / "m.pt", cells=25, claimed_cells=49)
        message = (
            f"checkpoint '{ckpt}' contradicts its sidecar: the sidecar's grid.cells is 49, the model's own"
        )
    else:  # the bundled model beside a sidecar copy that says 25 cells
        ckpt = tmp_path / "cslstm.pt"
        ckpt.write_bytes(CKPT.read_bytes())
        side = json.loads(CKPT.with_suffix(".json").read_text())
        side["grid"]["cells"] = 25
        ckpt.with_suffix(".json").write_text(json.dumps(side))
        message = f"sidecar '{ckpt.with_suffix('.json')}' disagrees with the one embedded in '{ckpt}' (grid)"
    out = tmp_path / "ev"
    one_line_error(evaluate(out, f"checkpoint={ckpt}", "progress=false"), message)
    assert not (out / "episodes").exists() and not (out / RUN_FILE).exists()


@pytest.mark.parametrize(
    "override, message",
    [
        ("policies=[cslstm,cslstm]", "policies lists cslstm twice: each runs once, e.g. policies=[cslstm]"),
        ("seeds=[1001,1002,1001]", "seeds lists 1001 twice: each runs once, e.g. seeds=[1001,1002]"),
        ("flows=[dense,dense]", "flows lists dense twice"),
        ("seeds=[-1]", "seeds must be whole numbers from 0 to 2147483647, got -1"),
        ("duration=inf", "duration must be a positive number of seconds, got inf"),
        ("duration=0", "duration must be a positive number of seconds, got 0"),
    ],
)
def test_repeated_or_out_of_range_values_are_refused_in_one_line(tmp_path, override, message):
    out = tmp_path / "ev"
    one_line_error(evaluate(out, override, "progress=false"), message)
    assert not out.exists()


def test_an_unwritable_out_dir_is_refused_before_sumo_starts(tmp_path, readonly_dir):
    (tmp_path / "file").write_text("x")
    under_a_file = tmp_path / "file" / "ev"
    one_line_error(evaluate(under_a_file, "progress=false"), f"out_dir '{under_a_file}' is under")
    read_only = readonly_dir / "ev"
    one_line_error(evaluate(read_only, "progress=false"), f"out_dir '{read_only}' is not writable")
    from cslstm.evaluate import run as evaluate_cslstm
    from datagen.files import OutputError

    with pytest.raises(OutputError, match=f"out_dir '{read_only}' is not writable .*Read-only file system"):
        evaluate_cslstm(compose_config("cslstm_evaluate", [f"out_dir={read_only}", f"checkpoint={CKPT}"]))


# ----------------------------------------------------------------------------------- the recorder
def test_a_killed_recorder_leaves_no_process(tmp_path):
    log = open(tmp_path / "rec.log", "w")
    rec = subprocess.Popen(
        [sys.executable, RECORD, "flows=[light,dense]", "duration=3000", "workers=2", "progress=false"]
        + [f"out_dir={tmp_path / 'sumo'}"],
        cwd=tmp_path,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        workers = wait_for(
            lambda: len([p for p, cmd in group_members(rec.pid) if "spawn_main" in cmd]) == 2, timeout=60
        )
        assert workers, (tmp_path / "rec.log").read_text()[-3000:]
        time.sleep(1.0)  # inside SUMO now
    finally:
        kill_leader_and_wait_for_group(rec, within_s=3.0)
    assert not (tmp_path / "sumo").exists()


def test_ctrl_c_in_the_recorder_is_one_line_and_leaves_no_process(tmp_path):
    rec = subprocess.Popen(
        [sys.executable, RECORD, "flows=[light,dense]", "duration=3000", "workers=2", "progress=false"]
        + [f"out_dir={tmp_path / 'sumo'}"],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        workers = wait_for(
            lambda: len([p for p, cmd in group_members(rec.pid) if "spawn_main" in cmd]) == 2, timeout=60
        )
        assert workers
        time.sleep(1.0)  # inside SUMO now
        os.killpg(rec.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the whole foreground group
        out, err = rec.communicate(timeout=20)
    finally:
        if rec.poll() is None:
            kill_leader_and_wait_for_group(rec, within_s=3.0)
    assert rec.returncode != 0
    assert err.strip().splitlines() == [f"interrupted; nothing was written ('{tmp_path / 'sumo'}' was not created)"]
    assert wait_for(lambda: not group_members(rec.pid), timeout=3.0)
    assert not (tmp_path / "sumo").exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_the_recorder_refuses_a_folder_with_a_foreign_file_and_keeps_it(tmp_path, recorded_dataset):
    out = tmp_path / "sumo"
    out.mkdir()
    for p in recorded_dataset.iterdir():
        (out / p.name).write_bytes(p.read_bytes())
    (out / "NOTES.txt").write_text("my notes")
    with pytest.raises(ConfigError, match=r"holds files no dataset writer wrote \(NOTES.txt\)"):
        record(compose_config("record", ["flows=[light]", "duration=10", f"out_dir={out}"]))
    # a file that appears while the dataset is being written: the swap is refused, the folder untouched
    (out / "NOTES.txt").unlink()
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    splits = {s: load_split(recorded_dataset, s) for s in ("train", "val", "test")}

    def write_split_then_a_user_writes(path, data, fmt, real=writer.write_split):
        real(path, data, fmt)
        (out / "NOTES.txt").write_text("written meanwhile")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(writer, "write_split", write_split_then_a_user_writes)
        with pytest.raises(writer.ForeignFilesError, match=r"NOTES.txt"):
            writer.write_dataset(out, "npz", splits, {"note": "new"})
    (out / "NOTES.txt").unlink()
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no stage left


def test_stale_stages_of_killed_writers_are_cleaned_and_live_ones_kept(tmp_path):
    out = tmp_path / "sumo"
    code = (
        "import sys, time; from pathlib import Path; from datagen.files import replace_dir\n"
        "def fill(stage):\n"
        "    (stage / 'TrainSet.npz').write_bytes(b'half')\n"
        "    time.sleep(600)\n"
        f"replace_dir(Path({str(out)!r}), fill)\n"
    )
    writer_proc = subprocess.Popen(
        [sys.executable, "-c", code], cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}
    )
    try:
        stage = wait_for(
            lambda: [p for p in tmp_path.glob(".sumo.partial-*") if (p / "TrainSet.npz").exists()], 60
        )
        assert stage and f".sumo.partial-{writer_proc.pid}@{socket.gethostname()}-" in stage[0].name
    finally:
        writer_proc.kill()
        writer_proc.wait()
    assert stage[0].exists()  # the kill left it
    mine = tmp_path / f".sumo.partial-{os.getpid()}@{socket.gethostname()}-abcd1234"  # a live writer's
    mine.mkdir()
    done = clean_stale_stages(out)
    assert not stage[0].exists() and mine.exists() and len(done) == 1 and f"pid {writer_proc.pid}" in done[0]
    mine.rmdir()
    # a kill between the two renames of the swap: the older dataset is put back
    aside = tmp_path / f".sumo.old-{writer_proc.pid}@{socket.gethostname()}"
    aside.mkdir()
    (aside / "meta.json").write_text("{}")
    clean_stale_stages(out)
    assert (out / "meta.json").read_text() == "{}" and not aside.exists()
    # and replace_dir cleans up before it stages
    (tmp_path / f".sumo.partial-{writer_proc.pid}@{socket.gethostname()}-zzzz9999").mkdir()
    replace_dir(out, lambda stage: (stage / "meta.json").write_text("[]"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sumo"]


@pytest.mark.parametrize("how", ["tmpfs", "monkeypatched"])
def test_a_full_disk_is_one_line_and_leaves_the_folder_as_it_was(tmp_path, how, request, monkeypatch):
    if how == "tmpfs":  # a real ENOSPC: a 64 KiB file system
        out = request.getfixturevalue("full_disk") / "sumo"
    else:  # where no tmpfs can be mounted: the writer's OSError, as the kernel would raise it
        import errno

        out = tmp_path / "sumo"

        def no_space(path, data, fmt):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

        monkeypatch.setattr(writer, "write_split", no_space)
    cfg = compose_config(
        "record",
        ["flows=[light]", "duration=10", "warmup_time=40", "workers=1", "progress=false", f"out_dir={out}"],
    )
    with pytest.raises(
        RecordError, match=f"writing the dataset into '{out}' failed \\(No space left on device\\)"
    ) as e:
        record(cfg)
    assert "\n" not in str(e.value)
    assert not out.exists() and not list(out.parent.glob(".sumo.*"))


def test_the_config_digest_covers_the_checkpoints_bytes_not_the_runtime_keys(tmp_path):
    import controller.experiment.config  # noqa: F401 - registers the resolvers the config uses
    from controller.experiment.run import config_digest

    ckpt = tmp_path / "cslstm.pt"
    ckpt.write_bytes(CKPT.read_bytes())

    def digest(*overrides):
        return config_digest(compose_config("evaluate", [f"checkpoint={ckpt}", *overrides]))

    base = digest()
    assert digest("out_dir=elsewhere", "progress=false", "resume=true", "gui=true") == base
    assert digest("duration=60") != base and digest("seeds=[7]") != base
    assert digest("policies=[sumo,frozen_time]") != base
    ckpt.write_bytes(CKPT.read_bytes() + b"retrained")  # same path, other model
    assert digest() != base
