"""Benchmark: converting synthetic full-size raw NGSIM (one period; all six periods as text files; the
data portal's whole CSV) and a full-length highD recording.

    python tests/bench/bench_convert.py [--vehicles 2200] [--highd-seconds 1000] [--format mat] [--no-highd]
        [--portal-rows 11800000] [--no-six] [--no-portal]

The inputs are written first (not timed) in the published formats (tests/raw_formats.py): an NGSIM period of
``--vehicles`` vehicles over ~16 min on a 2100 ft section (~1.15 M rows at the default, the size of the
US-101 and I-80 periods), and a highD recording of ``--highd-seconds`` with 2 x 3 lanes at 25 Hz; converted
in this process by ``datagen.conversion.convert``, exactly as ``python datagen/convert.py`` does.

The six periods (``--vehicles`` each) are written as the six text files and as the portal's CSV:
comma-separated, its 25 columns, ``NA`` in the arterial fields, ``global_time`` from each period's window
start (every vehicle enters inside its window), rows shuffled within each period, 1 % of the
freeway rows repeated, and the arterials (lankershim, peachtree) filling the file to ``--portal-rows`` rows
(11.8 M: the portal's full file). Each is converted by ``python datagen/convert.py`` in a child process,
whose wall time, CPU time (user + system: the wall time on a quiet machine, the converter being one process)
and peak RSS (``os.wait4``) are reported; the two outputs' digests must be equal.

Prints one JSON object as its last line. Targets: a full raw NGSIM period well under a minute on 2 cores;
the six text periods at once <= 2 GB peak RSS; the full portal file <= 3 min and <= 2 GB peak RSS.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))

DUPLICATE_FRACTION = 0.01
"""The share of the portal file's freeway rows written twice."""
PEAK_RSS_TARGET_MB = 2048.0
"""MB: the peak RSS of converting all six periods (text or portal CSV)."""
PORTAL_WALL_TARGET_S = 180.0
"""s: converting the portal's full file."""


def run_converter(raw: Path, out: Path) -> dict:
    """``python datagen/convert.py source=ngsim`` on ``raw`` in a child process: wall time, peak RSS,
    the output's digest."""
    cmd = [
        sys.executable,
        "datagen/convert.py",
        "source=ngsim",
        f"raw_dir={raw}",
        f"out_dir={out}",
        "progress=false",
    ]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    output = proc.stdout.read().decode()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode:
        raise SystemExit(f"datagen/convert.py failed on {raw}:\n{output}")
    meta = json.loads((out / "meta.json").read_text())
    return {
        "convert_s": round(wall, 1),
        "cpu_s": round(usage.ru_utime + usage.ru_stime, 1),
        "peak_rss_mb": round(usage.ru_maxrss / 1024, 1),
        "input_mb": round(sum(p.stat().st_size for p in raw.iterdir()) / 1e6, 1),
        "output_mb": round(sum(p.stat().st_size for p in out.iterdir()) / 1e6, 1),
        "samples": {s: c["rows"] for s, c in meta["counts"].items()},
        "digest": meta["digest"],
        "portal_files": meta["source"].get("portal_files"),
    }


def write_six_periods(tmp: Path, vehicles: int, portal_rows: int) -> tuple[Path, Path, dict]:
    """The six periods as text files and, with duplicates and arterial rows, as the portal's CSV."""
    import raw_formats as rf

    from datagen.ngsim import PERIODS

    rng = np.random.default_rng(0)
    text, portal = tmp / "six_text", tmp / "portal"
    text.mkdir()
    portal.mkdir()
    counts = {"freeway_rows": 0, "duplicates": 0, "arterial_rows": 0}
    with open(
        portal / "Next_Generation_Simulation__NGSIM__Vehicle_Trajectories_and_Supporting_Data.csv", "wb"
    ) as f:
        f.write((",".join(h.lower() for h in rf.PORTAL_HEADER) + "\n").encode())
        for p in PERIODS:
            rows = rf.synthetic_ngsim_period(vehicles, seed=p.ds_id, road=p.road)
            rf.write_ngsim_fast(text / p.distributed, rows)
            dup = rows[rng.random(len(rows)) < DUPLICATE_FRACTION]
            both = np.vstack([rows, dup])[rng.permutation(len(rows) + len(dup))]
            for i in range(0, len(both), 250_000):
                f.write(
                    rf.portal_lines(both[i : i + 250_000], p, p.location, False, int(rows[:, 1].min()), 0.0)
                )
            counts["freeway_rows"] += len(rows)
            counts["duplicates"] += len(dup)
        left = portal_rows - counts["freeway_rows"] - counts["duplicates"]
        seed = 100
        while left > 0:
            rows = rf.synthetic_ngsim_period(vehicles, seed=seed, road="i80")[:left]
            location = ("lankershim", "peachtree")[seed % 2]
            for i in range(0, len(rows), 250_000):
                f.write(
                    rf.portal_lines(rows[i : i + 250_000], PERIODS[0], location, True, int(rows[:, 1].min()))
                )
            counts["arterial_rows"] += len(rows)
            left -= len(rows)
            seed += 1
    counts["rows"] = counts["freeway_rows"] + counts["duplicates"] + counts["arterial_rows"]
    return text, portal, counts


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--vehicles", type=int, default=2200)
    ap.add_argument("--highd-seconds", type=float, default=1000.0)
    ap.add_argument("--format", default="mat", choices=["mat", "npz"], help="NGSIM output format")
    ap.add_argument("--no-highd", action="store_true")
    ap.add_argument("--portal-rows", type=int, default=11_800_000, help="rows of the portal's full file")
    ap.add_argument("--no-six", action="store_true", help="skip the six text periods")
    ap.add_argument("--no-portal", action="store_true", help="skip the portal CSV")
    args = ap.parse_args()

    import raw_formats as rf

    from datagen import ngsim
    from datagen.conversion import convert

    tmp = Path(tempfile.mkdtemp(prefix="bench-convert-"))
    out: dict = {}
    try:
        with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
            rows = rf.synthetic_ngsim_period(args.vehicles)
            raw = tmp / "ngsim"
            path = rf.write_ngsim(raw / ngsim.PERIODS[0].distributed, rows)
            t0 = time.perf_counter()
            ngsim.read_file(ngsim.PERIODS[0], path)
            read_s = time.perf_counter() - t0
            cfg = compose(
                "convert",
                [
                    "source=ngsim",
                    f"raw_dir={raw}",
                    f"out_dir={tmp / 'ngsim_out'}",
                    f"format={args.format}",
                    "progress=false",
                ],
            )
            t0 = time.perf_counter()
            meta = convert(cfg)
            wall = time.perf_counter() - t0
            out["ngsim"] = {
                "rows": int(len(rows)),
                "vehicles": args.vehicles,
                "input_mb": round(path.stat().st_size / 1e6, 1),
                "format": args.format,
                "read_s": round(read_s, 2),
                "convert_s": round(wall, 2),
                "rows_per_s": round(len(rows) / wall),
                "samples": {s: c["rows"] for s, c in meta["counts"].items()},
            }
            shutil.rmtree(tmp / "ngsim_out", ignore_errors=True)
            if not args.no_highd:
                rec = rf.synthetic_highd_recording(1, duration_s=args.highd_seconds, seed=0)
                files = rf.write_highd(tmp / "highd", rec)
                n_rows = sum(len(v.frames) for v in rec.vehicles)
                cfg = compose(
                    "convert",
                    [
                        "source=highd",
                        f"raw_dir={tmp / 'highd'}",
                        f"out_dir={tmp / 'highd_out'}",
                        "progress=false",
                    ],
                )
                t0 = time.perf_counter()
                meta = convert(cfg)
                wall = time.perf_counter() - t0
                out["highd"] = {
                    "rows_25hz": n_rows,
                    "vehicles": len(rec.vehicles),
                    "input_mb": round(files["tracks"].stat().st_size / 1e6, 1),
                    "convert_s": round(wall, 2),
                    "rows_per_s": round(n_rows / wall),
                    "samples": {s: c["rows"] for s, c in meta["counts"].items()},
                }
        if not (args.no_six and args.no_portal):
            t0 = time.perf_counter()
            text, portal, counts = write_six_periods(tmp, args.vehicles, args.portal_rows)
            out["inputs_written_s"] = round(time.perf_counter() - t0, 1)
            if not args.no_six:
                six = run_converter(text, tmp / "six_out")
                six.pop("portal_files")
                six["peak_rss_target_mb"] = PEAK_RSS_TARGET_MB
                six["peak_rss_ok"] = six["peak_rss_mb"] <= PEAK_RSS_TARGET_MB
                out["ngsim_six_periods"] = six
                shutil.rmtree(tmp / "six_out", ignore_errors=True)
            if not args.no_portal:
                csv = run_converter(portal, tmp / "portal_out")
                (report,) = csv.pop("portal_files")
                csv.update(counts)
                csv["duplicates_dropped"] = report["duplicates_dropped"]
                csv["skipped_locations"] = report["skipped_locations"]
                csv["outside_periods"] = report["outside_periods"]
                csv["targets"] = {"convert_s": PORTAL_WALL_TARGET_S, "peak_rss_mb": PEAK_RSS_TARGET_MB}
                csv["targets_ok"] = (
                    csv["convert_s"] <= PORTAL_WALL_TARGET_S and csv["peak_rss_mb"] <= PEAK_RSS_TARGET_MB
                )
                if not args.no_six:
                    csv["digest_equals_text"] = csv["digest"] == out["ngsim_six_periods"]["digest"]
                out["ngsim_portal"] = csv
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
