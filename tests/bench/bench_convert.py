"""Benchmark: converting a synthetic full-size raw NGSIM period and a full-length highD recording.

    python tests/bench/bench_convert.py [--vehicles 2200] [--highd-seconds 1000] [--format mat] [--no-highd]

The inputs are written first (not timed) in the published formats (tests/raw_formats.py): an NGSIM period of
``--vehicles`` vehicles over ~16 min on a 2100 ft section (~1.15 M rows at the default, the size of the
US-101 and I-80 periods), and a highD recording of ``--highd-seconds`` with 2 x 3 lanes at 25 Hz. Then
``datagen.conversion.convert`` runs on each, exactly as ``python datagen/convert.py`` does. Prints one JSON
object as its last line. Target: a full raw NGSIM period well under a minute on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--vehicles", type=int, default=2200)
    ap.add_argument("--highd-seconds", type=float, default=1000.0)
    ap.add_argument("--format", default="mat", choices=["mat", "npz"], help="NGSIM output format")
    ap.add_argument("--no-highd", action="store_true")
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
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
