"""The deployable model: a TorchScript file (``checkpoints/cslstm.pt``) that carries the JSON sidecar
saying how to feed it (embedded as ``cslstm.json``, :data:`EMBEDDED_SIDECAR`), with a readable copy
beside it (``checkpoints/cslstm.json``); :func:`load` checks the two against each other and against the
model's own attributes (``cells``, ``lanes``, ``hist_len``, ``fut_len``, ``d_s``, ...). What the sidecar
records and what is refused: docs/training.md, The export. ``python -m cslstm.export CHECKPOINT`` embeds
the readable copy into a TorchScript file that has none.

The TorchScript module is :class:`cslstm.model.CSLSTM` scripted:

- ``forward(hist, nbrs, nbr_batch, nbr_cell) -> (fut (T_f', B, 5), lat_prob (B, 3), lon_prob (B, 2))``:
  the most likely maneuver's bivariate Gaussian per future point (the MPC's input);
- ``predict_modes(hist, nbrs, nbr_batch, nbr_cell) -> (modes (6, T_f', B, 5), lat_prob, lon_prob)``.

``hist (T_h', B, 2)`` / ``nbrs (T_h', N, 2)``: float32 positions ``[localX, localY]`` in the sidecar's
units, relative to each target's current position, at the frames :func:`cslstm.model.history_offsets`
gives for the sidecar's ``t_h``, ``d_s`` and ``last_step`` (absent: ``d_s``, frames ``t - t_h .. t`` every
``d_s``), NaN where a vehicle was not observed (at most all but its last ``min_history`` frames;
absent: ``t_h``, full histories only);
``nbr_batch (N,)`` int64 target of each neighbour, ``nbr_cell (N,)`` int64 its flat grid cell
(``datagen.grid.social_grid`` layout). Output future points are frames ``t + d_s .. t + t_f``.

The sidecar records grid, t_h, t_f, d_s, frame rate, units, the lateral axis' direction, the
normalisation, the model sizes, the dataset's meta.json digest and the test metrics. :func:`load` refuses
(one line) a sidecar any of whose numbers the closed loop uses is not finite or out of its range
(:func:`value_problem`: the grid, the history layout, the normalisation, the calibration that sets the
lane envelopes' margins), and, given the SHA-256 a run recorded, a file whose bytes are no longer those;
:func:`check_against` compares a sidecar with what its reader feeds it (one check for every reader).

torch 2.13 marks ``torch.jit`` deprecated; it works, and the warning is kept out of users' faces here.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import hashlib
import io
import json
import math
import os
import sys
import warnings
from pathlib import Path

import torch
from omegaconf import OmegaConf

from datagen.dataset import UNIT_TO_M
from datagen.files import atomic_write, atomic_write_text

SIDECAR_FORMAT = "cslstm-torchscript/1"
EMBEDDED_SIDECAR = "cslstm.json"
"""The sidecar's name inside the TorchScript file (``torch.jit.save(..., _extra_files=...)``)."""
REQUIRED_KEYS = ("grid", "t_h", "t_f", "d_s", "frame_rate_hz", "units", "model")
"""What every sidecar has."""


class CheckpointError(ValueError):
    """A missing, corrupt or mismatching exported checkpoint (one line, names the file)."""


MAX_RMSE_M = 100.0
"""m: the largest validation RMSE per step a calibration may store (beyond it a prediction says nothing:
it is about the perception range of 110 m, paper, Future State Prediction)."""


@contextlib.contextmanager
def quiet_jit():
    """Silence torch.jit's deprecation notices (torch >= 2.10) around script/save/load."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        warnings.filterwarnings("ignore", category=FutureWarning)
        warnings.filterwarnings("ignore", message=r".*torch\.jit.*")
        yield


LATERAL_AXIS = "localX grows towards the left lane (lane ids grow by grid.left_step towards the left)"
"""The sidecar's ``lateral_axis``: the direction of the model's lateral coordinate."""
NORMALISATION_NOTE = (
    "applied inside the model: inputs and outputs are in the dataset's units, "
    "relative to the target's current position"
)
"""The sidecar's ``normalisation.note``."""
IO = {
    "forward": "(hist (T_h/d_s+1, B, 2), nbrs (T_h/d_s+1, N, 2), "
    "nbr_batch (N,) int64, nbr_cell (N,) int64) -> "
    "(fut (T_f/d_s, B, 5) [mu_x, mu_y, sigma_x, sigma_y, rho] of the most likely maneuver, "
    "lat_prob (B, 3), lon_prob (B, 2))",
    "predict_modes": "same inputs -> (modes (6, T_f/d_s, B, 5), lat_prob, lon_prob); mode = lon * 3 + lat",
    "positions": "[localX (lateral), localY (longitudinal)] relative to the target's current position; "
    "history frames t, t-last_step, then every d_s further back (T_h/d_s+1 points), NaN where unobserved "
    "(a vehicle with at least min_history frames); future t+d_s..t+t_f",
}
"""The sidecar's ``io``: the TorchScript module's entry points (see the module docstring)."""
MANEUVERS = {"lat": ["keep", "left", "right"], "lon": ["normal", "braking"]}
"""The sidecar's ``maneuvers``: class names in the order of the maneuver heads."""
SCALES = ("input_scale", "output_scale", "velocity_scale")
"""The model arguments the sidecar keeps under ``normalisation`` rather than ``model``."""


def build_sidecar(
    cfg, model_inputs: dict, *, dataset_meta: dict | None, run: dict, test_metrics: dict
) -> dict:
    """The sidecar of a model trained with the train config ``cfg`` (conf/train.yaml): ``model_inputs`` are
    the constructor arguments the data fixed (:meth:`cslstm.data.CSLSTMDataModule.model_inputs`),
    ``dataset_meta`` the dataset's meta.json (None: none), ``run`` what training produced
    (``best_checkpoint``, ``best_epoch``, ``epochs``, ``global_step``, ``train_samples``, ``val_samples``),
    ``test_metrics`` :func:`cslstm.metrics.evaluate_split` of the best model."""
    net = {k: v for k, v in OmegaConf.to_container(cfg.model, resolve=True).items() if k != "_target_"}
    net.update(model_inputs)
    d, g, m = cfg.data, cfg.data.grid, cfg.module
    meta = dataset_meta or {}
    lr = float(m.optimizer.lr)
    return {
        "model": {k: v for k, v in net.items() if k not in SCALES},
        "grid": {
            "cells": int(g.cells),
            "cell_length": float(g.cell_length),
            "lanes": int(g.lanes),
            "left_step": int(g.left_step),
        },
        "t_h": int(d.t_h),
        "t_f": int(d.t_f),
        "d_s": int(d.d_s),
        "last_step": int(model_inputs["last_step"]),
        "min_history": int(d.min_history),
        "frame_rate_hz": float(d.frame_rate_hz),
        "units": {"length": str(d.units)},
        "lateral_axis": LATERAL_AXIS,
        "normalisation": {
            **{k: net[k] for k in SCALES},
            "residual_cv": bool(net.get("residual_cv", True)),
            "note": NORMALISATION_NOTE,
        },
        "io": dict(IO),
        "maneuvers": {k: list(v) for k, v in MANEUVERS.items()},
        "dataset": {
            "root": str(d.root) if isinstance(d.root, str) else [str(r) for r in d.root],
            "digest": meta.get("digest"),
            "format": meta.get("format", d.get("format")),
            **({"parts": meta["parts"]} if "parts" in meta else {}),
        },
        "training": {
            "best_checkpoint": str(run["best_checkpoint"]),
            "best_epoch": int(run["best_epoch"]),
            "epochs": int(run["epochs"]),
            "global_step": int(run["global_step"]),
            "pretrain_epochs": int(m.pretrain_epochs),
            "mean_loss": str(m.mean_loss),
            "beta_nll": float(m.beta_nll),
            **{k: _plain(m.get(k)) for k in ("lat_class_weights", "lon_class_weights")},
            "lr": lr,
            "lr_final": lr if m.lr_final is None else float(m.lr_final),
            "batch_size": int(d.batch_size),
            "partial_share": float(d.partial_share),
            "seed": int(cfg.seed),
            "train_samples": int(run["train_samples"]),
            "val_samples": int(run["val_samples"]),
        },
        "test_metrics": test_metrics,
        "torch_version": torch.__version__,
    }


def _plain(value):
    """A config value as a plain JSON value (a list node as a list of floats)."""
    if OmegaConf.is_config(value):
        value = OmegaConf.to_container(value)
    return [float(v) for v in value] if isinstance(value, list) else value


def sidecar_path(path: str | os.PathLike) -> Path:
    """The readable copy of the sidecar beside the TorchScript file ``path``."""
    return Path(path).with_suffix(".json")


def script(net: torch.nn.Module) -> torch.jit.ScriptModule:
    net = net.eval()
    with quiet_jit():
        return torch.jit.script(net)


def sidecar_text(side: dict) -> str:
    return json.dumps(side, indent=2, sort_keys=True) + "\n"


def export(net: torch.nn.Module, path: str | os.PathLike, sidecar: dict) -> Path:
    """Script ``net`` (a CSLSTM) and write it with its sidecar embedded, then the sidecar's readable copy
    beside it, each file atomically (a kill between the two leaves a complete model; :func:`load` tells
    how to rewrite the copy). A sidecar that contradicts the net's own sizes is refused."""
    path = Path(path)
    scripted = script(net.cpu())
    side = {"format": SIDECAR_FORMAT, **sidecar}
    problem = record_problem(side, scripted)
    if problem is not None:
        raise CheckpointError(f"not exporting '{path}': {problem}")
    save_with_sidecar(scripted, path, side)
    return path


def save_with_sidecar(model: torch.jit.ScriptModule, path: str | os.PathLike, side: dict) -> None:
    """``model`` with ``side`` embedded into ``path``, then the readable copy (both atomic)."""
    text = sidecar_text(side)

    def save(tmp):
        with quiet_jit():
            torch.jit.save(model, tmp, _extra_files={EMBEDDED_SIDECAR: text})

    atomic_write(path, save)
    atomic_write_text(sidecar_path(path), text)


def _check_sidecar(meta, where: str) -> dict:
    if not isinstance(meta, dict) or meta.get("format") != SIDECAR_FORMAT:
        raise CheckpointError(
            f"{where} is not a {SIDECAR_FORMAT} sidecar "
            f"(format {meta.get('format') if isinstance(meta, dict) else None!r})"
        )
    for key in REQUIRED_KEYS:
        if key not in meta:
            raise CheckpointError(f"{where} lacks '{key}'")
    return meta


def read_sidecar(path: str | os.PathLike) -> dict:
    """The readable copy of the sidecar beside the TorchScript file ``path``."""
    side = sidecar_path(path)
    if not side.exists():
        raise CheckpointError(
            f"missing sidecar '{side}' beside checkpoint '{path}' (export with cslstm/train.py)"
        )
    try:
        meta = json.loads(side.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"corrupt sidecar '{side}': {exc}") from None
    return _check_sidecar(meta, f"sidecar '{side}'")


def _jit_load(path: Path, data: bytes | None = None) -> tuple[torch.jit.ScriptModule, str]:
    """The TorchScript module and its embedded sidecar's text ('' when it has none), from ``data`` (the
    file's bytes, read once) or the file."""
    extra = {EMBEDDED_SIDECAR: ""}
    try:
        with quiet_jit():
            source = io.BytesIO(data) if data is not None else str(path)
            model = torch.jit.load(source, map_location="cpu", _extra_files=extra)
    except Exception as exc:  # zip / pickle / TorchScript errors
        raise CheckpointError(
            f"corrupt checkpoint '{path}': {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        ) from None
    text = extra[EMBEDDED_SIDECAR]
    return model, text.decode() if isinstance(text, bytes) else str(text)


def read_embedded(path: str | os.PathLike, sha256: str | None = None) -> dict:
    """The sidecar embedded in the TorchScript file ``path``, checked as :func:`load` checks it (with
    ``sha256``: the bytes a run recorded): for readers of its metadata alone, e.g. frozen time's
    calibration."""
    return load(path, sha256)[1]


def record_problem(meta: dict, model) -> str | None:
    """Where ``meta`` contradicts what the model records about itself (its grid's cells and lanes, the
    history and future lengths, d_s, and every size in ``meta["model"]`` the model keeps as an
    attribute), in one phrase; None: nowhere."""
    g, d_s = meta["grid"], int(meta["d_s"])
    claims = [
        ("grid.cells", "cells", int(g["cells"])),
        ("t_h / d_s + 1", "hist_len", int(meta["t_h"]) // d_s + 1),
        ("t_f / d_s", "fut_len", int(meta["t_f"]) // d_s),
        ("d_s", "d_s", d_s),
    ]
    if "lanes" in g:
        claims.append(("grid.lanes", "lanes", int(g["lanes"])))
    claims += [
        (f"model.{k}", k, v) for k, v in (meta.get("model") or {}).items() if isinstance(v, int | float)
    ]
    for label, attr, value in claims:
        own = getattr(model, attr, None)
        if isinstance(own, bool | int | float) and abs(float(own) - float(value)) > 1e-9 * max(1.0, abs(own)):
            return f"the sidecar's {label} is {value}, the model's own {attr} is {own}"
    return None


def _whole(v, lo: int, hi: float = math.inf) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi


def _positive(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0


def value_problem(meta: dict) -> str | None:
    """The first number of the sidecar ``meta`` that the closed loop uses and that is not finite or out
    of its range, in one phrase (None: all are fine): the grid (cells, lanes >= 1, cell length > 0, the
    lateral direction +-1), the frame rate, the history layout (``1 <= d_s <= t_h, t_f``;
    ``1 <= last_step <= d_s``; ``0 <= min_history <= t_h``), the normalisation's scales (> 0) and the
    calibration (frames increasing from 1, every RMSE finite, from 0 to :data:`MAX_RMSE_M`, one per frame)."""
    return _grid_problem(meta.get("grid")) or _layout_problem(meta) or calibration_problem(meta.get("calibration"))


def _grid_problem(g) -> str | None:
    if not isinstance(g, dict):
        return f"grid is {g!r}, not a table"
    for key in ("cells", "lanes"):  # lanes: absent in the reference's sidecars
        if (key == "cells" or key in g) and not _whole(g.get(key), 1):
            return f"grid.{key} is {g.get(key)!r}, not a whole number >= 1"
    if not _positive(g.get("cell_length")):
        return f"grid.cell_length is {g.get('cell_length')!r}, not a positive length"
    if g.get("left_step", 1) not in (1, -1):
        return f"grid.left_step is {g.get('left_step')!r}, not +1 or -1"
    return None


def _layout_problem(meta: dict) -> str | None:
    """The frame rate, units, history layout and normalisation of :func:`value_problem`."""
    if not _positive(meta.get("frame_rate_hz")):
        return f"frame_rate_hz is {meta.get('frame_rate_hz')!r}, not a positive rate"
    length = (meta.get("units") or {}).get("length") if isinstance(meta.get("units"), dict) else None
    if length not in UNIT_TO_M:
        return f"units.length is {length!r}, not one of {sorted(UNIT_TO_M)}"
    d_s = meta.get("d_s")
    if not _whole(d_s, 1):
        return f"d_s is {d_s!r}, not a whole number of frames >= 1"
    for key in ("t_h", "t_f"):
        if not _whole(meta.get(key), d_s):
            return f"{key} is {meta.get(key)!r}, not a whole number of frames >= d_s={d_s}"
    if "last_step" in meta and not _whole(meta["last_step"], 1, d_s):
        return f"last_step is {meta['last_step']!r}, not a whole number of frames from 1 to d_s={d_s}"
    if "min_history" in meta and not _whole(meta["min_history"], 0, meta["t_h"]):
        return f"min_history is {meta['min_history']!r}, not a whole number of frames from 0 to t_h={meta['t_h']}"
    for key, v in (meta.get("normalisation") or {}).items():
        if key in SCALES and not all(_positive(x) for x in (v if isinstance(v, list) else [v])):
            return f"normalisation.{key} is {v!r}, not positive finite scales"
    return None


def calibration_problem(cal) -> str | None:
    """Where a sidecar's ``calibration`` (validation RMSE per step per predictor, :mod:`cslstm.calibrate`)
    is not usable as the lane envelopes' margins, in one phrase; None: nowhere (or no calibration)."""
    if not cal:
        return None
    frames = cal.get("frames") if isinstance(cal, dict) else None
    if not isinstance(frames, list) or not frames or not all(_whole(f, 1) for f in frames):
        return f"calibration.frames is {frames!r}, not a list of whole frames >= 1"
    if any(b <= a for a, b in zip(frames, frames[1:], strict=False)):
        return f"calibration.frames {frames} do not increase"
    for name, entry in cal.items():
        if not isinstance(entry, dict):
            continue
        for axis in ("lat", "lon"):
            v = entry.get(axis)
            if not isinstance(v, list) or len(v) != len(frames):
                return f"calibration.{name}.{axis} is not a list of {len(frames)} RMSE, one per frame"
            bad = next(
                (x for x in v if not isinstance(x, int | float) or not 0 <= x <= MAX_RMSE_M or isinstance(x, bool)),
                None,
            )
            if bad is not None or not all(math.isfinite(x) for x in v):
                return f"calibration.{name}.{axis} holds {bad!r}, not an RMSE from 0 to {MAX_RMSE_M:g} m"
    return None


def file_sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


_LOADED: dict[tuple[str, str], tuple[torch.jit.ScriptModule, dict]] = {}
"""The checkpoints this process loaded, by (path, SHA-256 of the bytes): read and checked once."""


def load(path: str | os.PathLike, sha256: str | None = None) -> tuple[torch.jit.ScriptModule, dict]:
    """The TorchScript model and its embedded sidecar, checked against each other and against the
    readable copy beside it (when there is one), its numbers (:func:`value_problem`), then by one small
    forward pass. The file is read once; with ``sha256`` (what a run recorded when it started) bytes
    with another digest are refused. A process loads each (path, bytes) once and reuses it.
    Raises :class:`CheckpointError` (one line naming the file) on anything wrong."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(
            f"missing checkpoint '{path}' (train one with cslstm/train.py, or use the bundled checkpoints/cslstm.pt)"
        )
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise CheckpointError(f"cannot read checkpoint '{path}': {exc.strerror or exc}") from None
    digest = hashlib.sha256(data).hexdigest()
    if sha256 is not None and digest != sha256:
        raise CheckpointError(
            f"checkpoint '{path}' changed since the run started (SHA-256 {digest[:12]}, the run's "
            f"{sha256[:12]}): restore it, or start a new run (without resume=true)"
        )
    cached = _LOADED.get((str(path), digest))
    if cached is None or (sidecar_path(path).exists() and read_sidecar(path) != cached[1]):
        cached = _LOADED[(str(path), digest)] = _load_bytes(path, data)
    return cached[0], copy.deepcopy(cached[1])  # a caller's changes stay its own


def _load_bytes(path: Path, data: bytes) -> tuple[torch.jit.ScriptModule, dict]:
    readable = read_sidecar(path) if sidecar_path(path).exists() else None
    model, text = _jit_load(path, data)
    if not text:
        raise CheckpointError(
            f"checkpoint '{path}' carries no embedded sidecar: embed the one beside it with "
            f"python -m cslstm.export {path}"
        )
    try:
        meta = _check_sidecar(json.loads(text), f"the sidecar embedded in '{path}'")
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"corrupt sidecar embedded in '{path}': {exc}") from None
    if readable is not None and readable != meta:
        differ = sorted(k for k in set(readable) | set(meta) if readable.get(k) != meta.get(k))
        raise CheckpointError(
            f"sidecar '{sidecar_path(path)}' disagrees with the one embedded in '{path}' "
            f"({', '.join(differ[:4])}): rewrite it from the model with python -m cslstm.export {path}"
        )
    problem = value_problem(meta)
    if problem is not None:
        raise CheckpointError(f"checkpoint '{path}': its sidecar's {problem}: re-export or recalibrate it")
    problem = record_problem(meta, model)
    if problem is not None:
        raise CheckpointError(f"checkpoint '{path}' contradicts its sidecar: {problem}")
    model.eval()
    hist_len = int(meta["t_h"]) // int(meta["d_s"]) + 1
    fut_len = int(meta["t_f"]) // int(meta["d_s"])
    g = meta["grid"]
    hist = torch.zeros(hist_len, 1, 2)
    hist[:, 0, 1] = torch.linspace(-1.0, 0.0, hist_len)
    nbrs = hist.clone()
    try:
        with torch.no_grad():
            fut, lat, lon = model(
                hist, nbrs, torch.zeros(1, dtype=torch.long), torch.tensor([int(g["cells"]) * 3 // 2])
            )
    except Exception as exc:
        raise CheckpointError(
            f"checkpoint '{path}' does not run with its sidecar's shapes (grid {g['cells']} cells, "
            f"{hist_len} history points): {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        ) from None
    if tuple(fut.shape) != (fut_len, 1, 5) or lat.shape[1] != 3 or lon.shape[1] != 2:
        raise CheckpointError(
            f"checkpoint '{path}' outputs {tuple(fut.shape)} future points, its sidecar says {fut_len} (t_f / d_s)"
        )
    return model, meta


def embed_sidecar(path: str | os.PathLike) -> str:
    """Make the TorchScript file ``path`` self-describing: a file without an embedded sidecar gets the
    readable copy beside it embedded (re-saved, the weights unchanged); then the readable copy is rewritten
    from the embedded sidecar. Returns what was done, in one line."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"missing checkpoint '{path}'")
    model, text = _jit_load(path)
    if text:
        meta = _check_sidecar(json.loads(text), f"the sidecar embedded in '{path}'")
        atomic_write_text(sidecar_path(path), sidecar_text(meta))
        return f"'{path}' carries its sidecar; rewrote its readable copy '{sidecar_path(path)}'"
    meta = read_sidecar(path)
    problem = record_problem(meta, model)
    if problem is not None:
        raise CheckpointError(f"not embedding '{sidecar_path(path)}' into '{path}': {problem}")
    save_with_sidecar(model, path, meta)
    return f"embedded '{sidecar_path(path)}' into '{path}' (the weights unchanged)"


def check_against(
    meta: dict,
    path: str | os.PathLike,
    *,
    grid: dict | None = None,
    grid_units: str | None = None,
    t_h: int | None = None,
    t_f: int | None = None,
    t_f_at_least: int | None = None,
    d_s: int | None = None,
    frame_rate_hz: float | None = None,
    units: str | None = None,
) -> None:
    """Raise :class:`CheckpointError` naming ``path`` where the sidecar differs from what its reader feeds
    it: the grid (``cells``, ``lanes``, ``cell_length``, and ``left_step`` unless ``grid_units`` is given;
    with ``grid_units`` the cell length is compared in metres and the lateral direction is the reader's to
    convert), the frames (``t_f_at_least``: the model predicts at least this far), the frame rate, the
    length units."""
    where = f"checkpoint '{path}'"
    model_units = meta["units"].get("length")
    if units is not None and units not in UNIT_TO_M:
        raise CheckpointError(f"the reader's units '{units}' are unknown (known: {sorted(UNIT_TO_M)})")
    if grid is not None:
        keys = ("cells", "cell_length", "lanes") + (() if grid_units else ("left_step",))
        got = {k: meta["grid"].get(k) for k in keys}
        want = {k: grid[k] for k in keys}
        if grid_units is not None:  # the cell length in metres
            got_m = float(got["cell_length"]) * UNIT_TO_M[model_units]
            want_m = float(want["cell_length"]) * UNIT_TO_M[grid_units]
            same = abs(got_m - want_m) <= 1e-6 * max(1.0, want_m) and all(
                got[k] is not None and int(got[k]) == int(want[k]) for k in ("cells", "lanes")
            )
        else:
            same = all(got[k] is not None and abs(float(got[k]) - float(want[k])) <= 1e-9 for k in keys)
        if not same:
            raise CheckpointError(
                f"{where} was trained on a {got['lanes']} x {got['cells']} grid of {got['cell_length']} "
                f"{model_units}, the reader's grid is {want['lanes']} x {want['cells']} of {want['cell_length']} "
                f"{grid_units or units or model_units}"
            )
    for name, want in (("t_h", t_h), ("t_f", t_f), ("d_s", d_s)):
        if want is not None and int(meta[name]) != int(want):
            raise CheckpointError(f"{where} has {name}={meta[name]} frames, the reader has {name}={want}")
    if t_f_at_least is not None and int(meta["t_f"]) < int(t_f_at_least):
        raise CheckpointError(f"{where} predicts t_f={meta['t_f']} frames, the reader needs {t_f_at_least}")
    if frame_rate_hz is not None and abs(float(meta["frame_rate_hz"]) - float(frame_rate_hz)) > 1e-6:
        raise CheckpointError(
            f"{where} was trained at {meta['frame_rate_hz']} Hz, the reader runs at {frame_rate_hz} Hz"
        )
    if units is not None and grid_units is None and model_units != units:
        raise CheckpointError(f"{where} works in '{model_units}', the data is in '{units}'")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m cslstm.export",
        description="Embed the sidecar beside a TorchScript CS-LSTM into it, and rewrite its readable copy.",
    )
    parser.add_argument("checkpoint", nargs="+", help="TorchScript files (e.g. checkpoints/cslstm.pt)")
    args = parser.parse_args(argv)
    try:
        for path in args.checkpoint:
            print(embed_sidecar(path))
    except (CheckpointError, OSError) as exc:
        sys.exit(f"error: {exc}")


if __name__ == "__main__":
    main()
