"""The run behind an evaluation's ``out_dir``: its identity, its lock, resume, and which files are its own.

One run at a time owns an ``out_dir``: the evaluation's leader (the process that launches the episodes)
holds ``out_dir/.lock`` (a ``filelock`` lock, which the system releases when the process dies) for the
run's whole life, so a second run into the same folder is refused in one line. The run's identity,
``out_dir/run.json`` (:class:`RunIdentity`), names it (``run_id``), digests the config that determines its
results (:func:`config_digest`, with the checkpoint's bytes) and counts the launches that worked on it
(``attempt``: a ``resume=true`` launch continues the same run, one with ``resume=false`` starts a new one
and removes the earlier run's files, :data:`RUN_OUTPUTS`). Every episode file carries ``run_id`` and
``config_digest``; :func:`owns` is what :func:`controller.experiment.report.aggregate` keeps. A job
writes only while its launch still owns the folder (:func:`still_current`), so a job that outlived its
leader never writes into the next run.
"""

from __future__ import annotations

import contextlib
import datetime
import hashlib
import json
import os
import socket
import uuid
from dataclasses import asdict, dataclass
from pathlib import Path

import filelock
from omegaconf import DictConfig, OmegaConf

from controller.loop.clips import CLIPS_DIR
from controller.loop.recording import PERCEIVED_DIR
from datagen.files import atomic_write_text

RUN_FILE = "run.json"
"""The run's identity in ``out_dir``."""
LOCK_FILE = ".lock"
"""Held by the run's leader for the run's life."""
RUN_ENV = "LANECHANGE_MPC_RUN"
"""Environment variable the leader sets to its launch (``run_id/attempt``), inherited by local workers."""
EPISODES_DIR = "episodes"
TRACES_DIR = "traces"
REPORT_FILES = (
    "results.json",
    "traces.csv",
    "fig4_lateral_position.png",
    "fig5_velocity.png",
    "fig6_acceleration.png",
    "fig7_leader_distance.png",
    "lane_change_top_down.png",
    "lane_changes.gif",
    "lane_changes.mp4",
)
"""What :func:`controller.experiment.report.aggregate` writes into ``out_dir`` (the report and its plots)."""
PLOT_SUFFIX = ".png"
ANIMATION_SUFFIXES = (".gif", ".mp4")
RUNTIME_KEYS = (
    "out_dir",
    "progress",
    "gui",
    "gui_keep_open",
    "gui_delay_ms",
    "gui_view",
    "animation",
    "resume",
    "figures_dir",
    "episode",
    "hydra",
)
"""Config keys that do not change an episode's result (left out of the config digest)."""


class RunError(ValueError):
    """An ``out_dir`` that cannot take this run (in use, or a resume of another config), in one line."""


@dataclass(frozen=True)
class RunIdentity:
    """``out_dir/run.json``: which run owns the folder and which launch of it is working on it."""

    run_id: str
    config_digest: str
    attempt: int
    pid: int
    """The leader's process id (its workers are its children)."""
    host: str
    started: str
    episodes: tuple[str, ...]
    """The run's episode names (``<flow>_s<seed>``)."""
    policies: tuple[str, ...]

    @property
    def launch(self) -> str:
        return f"{self.run_id}/{self.attempt}"

    def owns(self, record: dict) -> bool:
        """Whether an episode record (an ``episodes/*.json``) belongs to this run."""
        return record.get("run_id") == self.run_id and record.get("config_digest") == self.config_digest


def config_digest(cfg: DictConfig) -> str:
    """SHA-256 of everything that determines the episodes' results: the resolved config less
    :data:`RUNTIME_KEYS`, and the bytes of every checkpoint a policy's predictor loads."""
    plain = OmegaConf.to_container(
        OmegaConf.masked_copy(cfg, [k for k in cfg if k not in RUNTIME_KEYS]), resolve=True
    )
    files = {}
    for policy in cfg.policies:
        node = cfg.predictors.get(policy)
        if node is not None and "checkpoint" in node:
            path = Path(str(node.checkpoint))
            files[str(path)] = _file_sha256(path) if path.is_file() else None
    text = json.dumps({"config": plain, "checkpoints": files}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_run(out_dir: Path) -> RunIdentity | None:
    """The run that owns ``out_dir`` (None: none, or an unreadable ``run.json``)."""
    try:
        d = json.loads((Path(out_dir) / RUN_FILE).read_text())
        return RunIdentity(**{**d, "episodes": tuple(d["episodes"]), "policies": tuple(d["policies"])})
    except (OSError, ValueError, TypeError, KeyError):
        return None


def episode_files(out_dir: Path, name: str) -> tuple[Path, Path]:
    """An episode's record and trace: ``episodes/<name>.json`` and ``traces/<name>.csv``."""
    return Path(out_dir) / EPISODES_DIR / f"{name}.json", Path(out_dir) / TRACES_DIR / f"{name}.csv"


def read_episode(path: Path) -> dict | None:
    try:
        d = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return d if isinstance(d, dict) else None


def finished(record: dict | None) -> bool:
    """An episode record in which every policy ran to the end (a failed policy is retried on resume)."""
    return (
        bool(record)
        and bool(record.get("policies"))
        and not any(r.get("failed") for r in record["policies"].values())
    )


class RunLock:
    """``out_dir/.lock``, held by the leader for the run's life; :meth:`acquire` refuses (one line) when
    another live process holds it."""

    def __init__(self, out_dir: Path) -> None:
        self.out_dir = Path(out_dir)
        self._lock = filelock.FileLock(str(self.out_dir / LOCK_FILE), timeout=0, thread_local=False)

    def acquire(self) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        try:
            self._lock.acquire()
        except filelock.Timeout:
            holder = read_run(self.out_dir)
            who = (
                f" (run {holder.run_id[:8]}, pid {holder.pid} on {holder.host}, since {holder.started})"
                if holder
                else ""
            )
            raise RunError(
                f"out_dir '{self.out_dir}' is in use by another run{who}: wait for it to end, "
                "or choose another out_dir="
            ) from None

    def release(self) -> None:
        with contextlib.suppress(OSError):
            self._lock.release()


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def start_run(cfg: DictConfig, episodes: list[str]) -> tuple[RunIdentity, RunLock, list[str]]:
    """The leader's part, before any job starts: take the lock, then continue the run in ``out_dir``
    (``resume=true``, same config digest) or start a new one (removing the earlier run's files); write
    ``run.json`` and tell local workers the launch (:data:`RUN_ENV`). Returns the identity, the held
    lock (release it at the end) and one line per note for the user."""
    out_dir = Path(str(cfg.out_dir))
    lock = RunLock(out_dir)
    lock.acquire()
    try:
        digest = config_digest(cfg)
        previous = read_run(out_dir)
        notes = []
        if bool(cfg.get("resume", False)) and previous is not None:
            if previous.config_digest != digest:
                raise RunError(
                    f"resume=true: out_dir '{out_dir}' holds run {previous.run_id[:8]} of another config "
                    f"(digest {previous.config_digest[:12]}, this config's {digest[:12]}): resume it with its "
                    "own config, run without resume=true to start over, or choose another out_dir="
                )
            run_id, attempt = previous.run_id, previous.attempt + 1
            removed = remove_outputs(out_dir, keep=previous)
            notes.append(f"resuming run {run_id[:8]} in {out_dir} (launch {attempt})")
        else:
            if bool(cfg.get("resume", False)):
                notes.append(f"resume=true: no earlier run in {out_dir}, starting a new one")
            run_id, attempt = uuid.uuid4().hex, 1
            removed = remove_outputs(out_dir, keep=None)
        if removed:
            notes.append(f"removed {removed} file(s) of earlier runs from {out_dir}")
        run = RunIdentity(
            run_id=run_id,
            config_digest=digest,
            attempt=attempt,
            pid=os.getpid(),
            host=socket.gethostname(),
            started=_now(),
            episodes=tuple(episodes),
            policies=tuple(str(p) for p in cfg.policies),
        )
        atomic_write_text(out_dir / RUN_FILE, json.dumps(asdict(run), indent=2) + "\n")
        os.environ[RUN_ENV] = run.launch
    except BaseException:
        lock.release()
        raise
    return run, lock, notes


def remove_outputs(out_dir: Path, keep: RunIdentity | None) -> int:
    """Remove what earlier runs wrote into ``out_dir``: the report and plots (:data:`REPORT_FILES`) and
    every episode record, trace, clips and perceived-tracks file, except, with ``keep``, the episodes that run finished.
    Only these names are touched. Returns how many files went."""
    removed = 0
    for name in REPORT_FILES:
        p = out_dir / name
        if p.is_file() and (keep is None or p.suffix in ANIMATION_SUFFIXES or p.suffix == PLOT_SUFFIX):
            p.unlink()
            removed += 1
    records = sorted((out_dir / EPISODES_DIR).glob("*.json")) if (out_dir / EPISODES_DIR).is_dir() else []
    traces = sorted((out_dir / TRACES_DIR).glob("*.csv")) if (out_dir / TRACES_DIR).is_dir() else []
    clips = sorted((out_dir / CLIPS_DIR).glob("*.npz")) if (out_dir / CLIPS_DIR).is_dir() else []
    tracks = sorted((out_dir / PERCEIVED_DIR).glob("*.npz")) if (out_dir / PERCEIVED_DIR).is_dir() else []
    kept = set()
    if keep is not None:
        kept = {p.stem for p in records if (r := read_episode(p)) is not None and keep.owns(r)}
    for p in [*records, *traces, *clips]:
        if p.stem not in kept:
            p.unlink()
            removed += 1
    for p in tracks:  # <episode>_<policy>.npz: kept with its episode
        if not any(p.stem.startswith(f"{name}_") for name in kept):
            p.unlink()
            removed += 1
    return removed


def job_run(out_dir: Path) -> RunIdentity | None:
    """The run a job works for: ``out_dir``'s, if it is the launch this job's leader started (None: the
    folder belongs to another launch by now, and the job must not write)."""
    run = read_run(out_dir)
    launch = os.environ.get(RUN_ENV)
    if run is None or (launch is not None and launch != run.launch):
        return None
    return run


def still_current(out_dir: Path, run: RunIdentity) -> bool:
    """Whether ``run``'s launch still owns ``out_dir`` (checked by a job right before it writes)."""
    now = read_run(out_dir)
    return now is not None and now.launch == run.launch


def finish_run(out_dir: Path, run: RunIdentity, lock: RunLock) -> None:
    """The end of the leader's launch: release the lock (the folder is free for the next run)."""
    lock.release()
    if os.environ.get(RUN_ENV) == run.launch:
        del os.environ[RUN_ENV]
