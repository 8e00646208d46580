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

Only what a run of the project wrote is ever removed (:func:`foreign_entries`): a folder without a
``run.json``, or with anything beside the names a run writes (its report, and the records, traces, clips
and perceived tracks of the episodes its ``run.json`` lists), is refused in one line and left as it is;
a report file whose bytes differ from the digest the run recorded when it ended (``outputs``) counts as
someone else's. A live run is known by more than its lock file: the leader's pid, host and process start
time in ``run.json`` (:func:`live_leader`), so deleting ``.lock`` does not let a second run in.
"""

from __future__ import annotations

import contextlib
import datetime
import hashlib
import json
import os
import re
import socket
import uuid
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import filelock
from omegaconf import DictConfig, OmegaConf

from controller.loop.clips import CLIPS_DIR
from controller.loop.recording import PERCEIVED_DIR
from datagen.files import atomic_write_text

SWEEP_DIR = ".jobs"
"""Hydra's sweep folder under ``out_dir`` (``hydra.sweep.dir``)."""
CHECKPOINT_KEYS = ("checkpoint", "calibration")
"""The keys of a predictor's config that name an exported checkpoint it reads."""
_ATOMIC_TMP = re.compile(r"^\.(?P<name>.+)\.[a-z0-9_]{8}$")
"""A temporary file :func:`datagen.files.atomic_write` left beside ``name`` (mkstemp's 8 characters)."""

RUN_FILE = "run.json"
"""The run's identity in ``out_dir``."""
LOCK_FILE = ".lock"
"""Held by the run's leader for the run's life."""
AGGREGATE_LOCK = ".aggregate.lock"
"""Taken around reading the episodes and writing the report, so parallel jobs' reports never regress."""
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
    pid_start: int | None = None
    """The leader's start time (clock ticks since boot, ``/proc/<pid>/stat``): tells it from a later
    process that got the same pid."""
    checkpoints: dict = field(default_factory=dict)
    """``{path: SHA-256}`` of every exported checkpoint the run's predictors read (None: missing); each
    job loads exactly these bytes (:func:`controller.experiment.config.make_driver_factory`)."""
    outputs: dict = field(default_factory=dict)
    """``{report file: SHA-256}`` of the report files in ``out_dir`` when the launch ended."""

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
    text = json.dumps({"config": plain, "checkpoints": checkpoint_digests(cfg)}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def checkpoint_digests(cfg: DictConfig) -> dict[str, str | None]:
    """``{path: SHA-256}`` (None: no such file) of every checkpoint a predictor of the run reads: each
    policy's, and frozen time's (the baseline every MPC policy is scored against, and whose margins
    come from the export, ``calibration``)."""
    names = [str(p) for p in cfg.policies if p in cfg.predictors]
    if names and "frozen_time" in cfg.predictors and "frozen_time" not in names:
        names.append("frozen_time")
    files = {}
    for name in names:
        node = cfg.predictors[name]
        for key in CHECKPOINT_KEYS:
            if node.get(key) is not None:
                path = Path(str(node[key]))
                files[str(path)] = _file_sha256(path) if path.is_file() else None
    return files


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
        known = {f.name for f in fields(RunIdentity)}
        d = {k: v for k, v in d.items() if k in known}
        return RunIdentity(**{**d, "episodes": tuple(d["episodes"]), "policies": tuple(d["policies"])})
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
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
            raise RunError(_in_use(self.out_dir, read_run(self.out_dir))) from None
        holder = read_run(self.out_dir)
        if holder is not None and live_leader(holder):  # its lock file was deleted under it
            self.release()
            raise RunError(_in_use(self.out_dir, holder))

    def release(self) -> None:
        with contextlib.suppress(OSError):
            self._lock.release()


def _in_use(out_dir: Path, holder: RunIdentity | None) -> str:
    who = (
        f" (run {holder.run_id[:8]}, pid {holder.pid} on {holder.host}, since {holder.started})" if holder else ""
    )
    return f"out_dir '{out_dir}' is in use by another run{who}: wait for it to end, or choose another out_dir="


def process_start(pid: int) -> int | None:
    """Process ``pid``'s start time in clock ticks since boot (``/proc/<pid>/stat`` field 22), None where
    there is no such process (or no /proc)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(stat[stat.rindex(")") + 2 :].split()[19])


def live_leader(run: RunIdentity) -> bool:
    """Whether ``run``'s leader is still running: a process of this host with its pid and start time
    (another process's, not this one; a run of another host counts as ended, its lock is what guards it)."""
    if run.host != socket.gethostname() or run.pid == os.getpid():
        return False
    started = process_start(run.pid)
    return started is not None and (run.pid_start is None or started == run.pid_start)


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def start_run(cfg: DictConfig, episodes: list[str]) -> tuple[RunIdentity, RunLock, list[str]]:
    """The leader's part, before any job starts: take the lock, then continue the run in ``out_dir``
    (``resume=true``, same config digest) or start a new one (removing the earlier run's files); write
    ``run.json`` and tell local workers the launch (:data:`RUN_ENV`). Returns the identity, the held
    lock (release it at the end) and one line per note for the user."""
    out_dir = Path(str(cfg.out_dir))
    lock = RunLock(out_dir)
    had_lock = (out_dir / LOCK_FILE).exists()
    lock.acquire()
    try:
        checkpoints = checkpoint_digests(cfg)
        digest = config_digest(cfg)
        previous = read_run(out_dir)
        foreign = foreign_entries(out_dir, previous)
        if foreign:
            shown = ", ".join(foreign[:3]) + (f" and {len(foreign) - 3} more" if len(foreign) > 3 else "")
            if not had_lock:  # the folder is left exactly as it was
                lock.release()
                (out_dir / LOCK_FILE).unlink(missing_ok=True)
            raise RunError(
                f"out_dir '{out_dir}' holds files no evaluation run wrote ({shown}): refusing to remove "
                "or overwrite them; move them, or choose another out_dir="
            )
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
            removed = remove_outputs(out_dir, keep=None, previous=previous)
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
            pid_start=process_start(os.getpid()),
            checkpoints=checkpoints,
        )
        atomic_write_text(out_dir / RUN_FILE, json.dumps(asdict(run), indent=2) + "\n")
        os.environ[RUN_ENV] = run.launch
    except BaseException:
        lock.release()
        raise
    return run, lock, notes


def own_entries(out_dir: Path, run: RunIdentity) -> dict[str, Path]:
    """The files in ``out_dir`` that ``run`` (or an earlier launch of the project's runs with its
    ``run.json``) wrote, by path relative to ``out_dir``: its report (:data:`REPORT_FILES`), and the
    record, trace, clips and perceived tracks of each episode it lists, and temporary files an atomic
    write of one of them left when killed."""
    names = {f"{EPISODES_DIR}/{e}.json" for e in run.episodes}
    names |= {f"{TRACES_DIR}/{e}.csv" for e in run.episodes}
    names |= {f"{CLIPS_DIR}/{e}.npz" for e in run.episodes}
    names |= {f"{PERCEIVED_DIR}/{e}_{p}.npz" for e in run.episodes for p in run.policies}
    names |= set(REPORT_FILES)
    own = {}
    for folder in (out_dir, *(out_dir / d for d in (EPISODES_DIR, TRACES_DIR, CLIPS_DIR, PERCEIVED_DIR))):
        if not folder.is_dir():
            continue
        for p in folder.iterdir():
            rel = p.relative_to(out_dir).as_posix()
            m = _ATOMIC_TMP.match(p.name)
            tmp_of = (p.parent / m["name"]).relative_to(out_dir).as_posix() if m else None
            if p.is_file() and not p.is_symlink() and (rel in names or tmp_of in names):
                own[rel] = p
    return own


def foreign_entries(out_dir: Path, run: RunIdentity | None) -> list[str]:
    """What in ``out_dir`` no run of the project wrote (sorted, relative paths; empty: the folder may be
    taken): everything but the lock, where there is no ``run.json``; else everything beside
    :func:`own_entries` of that run, its ``run.json``, lock and Hydra's sweep folder, and every report file
    whose bytes are not the ones the run recorded when it ended."""
    if not out_dir.is_dir():
        return []
    top = {RUN_FILE, LOCK_FILE, AGGREGATE_LOCK, SWEEP_DIR, EPISODES_DIR, TRACES_DIR, CLIPS_DIR, PERCEIVED_DIR}
    if run is None:
        return sorted(p.name for p in out_dir.iterdir() if p.name not in (LOCK_FILE, AGGREGATE_LOCK))
    own = own_entries(out_dir, run)
    foreign = [
        rel
        for folder in (out_dir, *(out_dir / d for d in (EPISODES_DIR, TRACES_DIR, CLIPS_DIR, PERCEIVED_DIR)))
        if folder.is_dir() and not folder.is_symlink()
        for p in folder.iterdir()
        if (rel := p.relative_to(out_dir).as_posix()) not in own and not (folder == out_dir and p.name in top)
    ]
    foreign += [
        f"{d} (a link)" for d in (EPISODES_DIR, TRACES_DIR, CLIPS_DIR, PERCEIVED_DIR) if (out_dir / d).is_symlink()
    ]
    for name, digest in run.outputs.items():
        p = out_dir / name
        if name in own and digest is not None and _file_sha256(p) != digest:
            foreign.append(f"{name} (changed since the run wrote it)")
    return sorted(foreign)


def remove_outputs(out_dir: Path, keep: RunIdentity | None, previous: RunIdentity | None = None) -> int:
    """Remove what the earlier run ``previous`` (default: ``keep``) wrote into ``out_dir``
    (:func:`own_entries`): its report and plots and every episode file, except, with ``keep``, the files
    of the episodes that run finished (and its report, which is aggregated anew). Nothing else is
    touched. Returns how many files went."""
    previous = previous if previous is not None else keep
    if previous is None:
        return 0
    own = own_entries(out_dir, previous)
    kept = set()
    if keep is not None:
        kept = {
            e
            for e in keep.episodes
            if (r := read_episode(episode_files(out_dir, e)[0])) is not None and keep.owns(r)
        }
    keep_names = {f"{EPISODES_DIR}/{e}.json" for e in kept} | {f"{TRACES_DIR}/{e}.csv" for e in kept}
    keep_names |= {f"{CLIPS_DIR}/{e}.npz" for e in kept}
    keep_names |= {f"{PERCEIVED_DIR}/{e}_{p}.npz" for e in kept for p in keep.policies} if keep else set()
    if keep is not None:  # the report is aggregated anew; its plots are redrawn
        keep_names |= {n for n in REPORT_FILES if Path(n).suffix not in (PLOT_SUFFIX, *ANIMATION_SUFFIXES)}
    removed = 0
    for rel, p in own.items():
        if rel not in keep_names:
            p.unlink(missing_ok=True)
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
    """The end of the leader's launch: record the report files' digests in ``run.json`` (``outputs``:
    what a later run may remove), then release the lock (the folder is free for the next run)."""
    try:
        if still_current(out_dir, run):
            outputs = {n: _file_sha256(out_dir / n) for n in REPORT_FILES if (out_dir / n).is_file()}
            ended = replace(read_run(out_dir) or run, outputs=outputs)
            atomic_write_text(out_dir / RUN_FILE, json.dumps(asdict(ended), indent=2) + "\n")
    except OSError:  # a full disk: the report files stay the run's by name
        pass
    finally:
        lock.release()
        if os.environ.get(RUN_ENV) == run.launch:
            del os.environ[RUN_ENV]


def kept_note(out_dir: Path, run: RunIdentity) -> str:
    """What a launch of ``run`` left in ``out_dir``, in one phrase (for the line of an interrupted run)."""
    done = sum(
        1 for e in run.episodes if (r := read_episode(episode_files(out_dir, e)[0])) and run.owns(r) and finished(r)
    )
    return (
        f"{done} of {len(run.episodes)} episode(s) finished and kept in {out_dir} "
        "(run again with resume=true to finish the others)"
    )
