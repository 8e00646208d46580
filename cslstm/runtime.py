"""ONNX Runtime backend of the exported CS-LSTM, built at load from the TorchScript file (the interchange
format: nothing is written beside it).

:class:`OnnxCSLSTM` has the TorchScript module's two entry points, ``forward`` and ``predict_modes``
(:mod:`cslstm.export`, ``io``), with the same inputs and outputs as torch tensors; each is exported on
first use with ``torch.onnx.export`` from a :class:`cslstm.model.CSLSTM` that carries the TorchScript
file's weights and its sidecar's sizes, and run by an ``onnxruntime`` CPU session. After the export the
session is checked against the TorchScript module on a probe batch (partial histories, several
neighbours in one row): a difference above :data:`PROBE_TOLERANCE` refuses the backend in one line, so
a model file whose code differs from :mod:`cslstm.model` is never run silently. Sessions are cached per
file, entry point and thread count, so every episode of a worker pays the export once.

``onnxruntime`` and ``onnx`` are the optional extra ``onnx`` (``pip install -e .[onnx]``).
"""

from __future__ import annotations

import functools
import io
import os
import warnings
from pathlib import Path

import numpy as np
import torch

from cslstm.export import SCALES, CheckpointError

ENTRY_POINTS = ("forward", "predict_modes")
"""The TorchScript module's entry points this backend runs."""
INPUT_NAMES = ("hist", "nbrs", "nbr_batch", "nbr_cell")
OPSET = 18
"""ONNX opset of the export (ScatterElements with ``reduction=add`` needs >= 16)."""
PROBE_TOLERANCE = 1e-3
"""Largest difference (model units, any output) between the session and the TorchScript module on the
probe batch for the backend to be used: float32 reassociation stays far below it, a wrong graph far above."""
PROBE_TARGETS = 3
"""Targets of the probe batch."""


def require():
    """The ``onnx`` and ``onnxruntime`` modules; a one-line ``ImportError`` saying how to install them."""
    try:
        import onnx
        import onnxruntime
    except ImportError as exc:
        raise ImportError(
            f"predictor backend onnxruntime needs the optional extra: pip install -e .[onnx] ({exc})"
        ) from None
    return onnx, onnxruntime


def eager_model(model: torch.jit.ScriptModule, meta: dict) -> torch.nn.Module:
    """A :class:`cslstm.model.CSLSTM` with the sizes of the sidecar ``meta`` and the weights of the
    TorchScript ``model`` (every parameter and buffer, strictly)."""
    from cslstm.model import CSLSTM

    norm = meta.get("normalisation") or {}
    net = CSLSTM(**(meta.get("model") or {}), **{k: tuple(norm[k]) for k in SCALES if k in norm})
    net.load_state_dict(model.state_dict(), strict=True)
    return net.eval()


class _Entry(torch.nn.Module):
    """One entry point of the CS-LSTM as ``forward`` (what ``torch.onnx.export`` exports)."""

    def __init__(self, net: torch.nn.Module, entry: str) -> None:
        super().__init__()
        self.net, self.entry = net, entry

    def forward(self, hist, nbrs, nbr_batch, nbr_cell):
        return getattr(self.net, self.entry)(hist, nbrs, nbr_batch, nbr_cell)


def probe_inputs(meta: dict) -> tuple[torch.Tensor, ...]:
    """A small batch in the model's layout: ``PROBE_TARGETS`` targets, two neighbours sharing each
    target's front cell and one behind, the first neighbour's oldest half of the history unobserved (NaN),
    so the export traces the partial-history padding and the social pooling's accumulation."""
    hist_len = int(meta["t_h"]) // int(meta["d_s"]) + 1
    cells = int(meta["grid"]["cells"])
    gen = torch.Generator().manual_seed(0)
    t = torch.linspace(-1.0, 0.0, hist_len)[:, None, None]
    vel = torch.tensor([0.1, 2.5]) + 0.2 * torch.rand(1, 4 * PROBE_TARGETS, 2, generator=gen)
    tracks = t * vel * hist_len  # (T, B + 3 B, 2): straight tracks ending at 0
    hist = tracks[:, :PROBE_TARGETS].contiguous()
    offset = torch.tensor([[0.0, 12.0], [0.5, 13.0], [-3.6, -15.0]]).repeat(PROBE_TARGETS, 1)
    nbrs = (tracks[:, PROBE_TARGETS:] + offset).contiguous()
    nbrs[: hist_len // 2, 0] = float("nan")
    nbr_batch = torch.arange(PROBE_TARGETS).repeat_interleave(3)
    front, back = cells + cells // 2 + 3, 2 * cells + cells // 2 - 3
    nbr_cell = torch.tensor([front, front, back]).repeat(PROBE_TARGETS)
    return hist, nbrs, nbr_batch, nbr_cell


def _export(net: torch.nn.Module, entry: str, example: tuple) -> bytes:
    """The ONNX graph of ``net``'s ``entry``, batch and neighbour counts dynamic."""
    onnx, _ = require()
    n_out = 3
    names = [f"out{i}" for i in range(n_out)]
    batch_axis = {"forward": 1, "predict_modes": 2}[entry]
    dynamic = {"hist": {1: "B"}, "nbrs": {1: "N"}, "nbr_batch": {0: "N"}, "nbr_cell": {0: "N"}}
    dynamic.update({names[0]: {batch_axis: "B"}, names[1]: {0: "B"}, names[2]: {0: "B"}})
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the exporter's tracer warnings about shapes it keeps dynamic
        torch.onnx.export(
            _Entry(net, entry),
            example,
            buf,
            dynamo=False,
            input_names=list(INPUT_NAMES),
            output_names=names,
            dynamic_axes=dynamic,
            opset_version=OPSET,
        )
    graph = onnx.load_from_string(buf.getvalue())
    # The social pooling's index_add_ into zeros is exported as ScatterElements without a reduction, which
    # keeps one of the neighbours that share an output row; with reduction=add it sums them, as torch does.
    for node in graph.graph.node:
        if node.op_type == "ScatterElements" and not any(a.name == "reduction" for a in node.attribute):
            node.attribute.append(onnx.helper.make_attribute("reduction", "add"))
    return graph.SerializeToString()


class OnnxCSLSTM:
    """``forward`` / ``predict_modes`` of the TorchScript CS-LSTM ``model`` (sidecar ``meta``) through
    ONNX Runtime sessions of ``num_threads`` intra-op threads (None: onnxruntime's default)."""

    def __init__(
        self, model: torch.jit.ScriptModule, meta: dict, num_threads: int | None, where: str = "checkpoint"
    ) -> None:
        require()
        self.model, self.meta, self.num_threads, self.where = model, meta, num_threads, where
        self._sessions: dict[str, object] = {}

    def _session(self, entry: str):
        if entry not in self._sessions:
            _, ort = require()
            net = eager_model(self.model, self.meta)
            probe = probe_inputs(self.meta)
            opts = ort.SessionOptions()
            opts.intra_op_num_threads = int(self.num_threads or 0)
            opts.inter_op_num_threads = 1
            opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
            sess = ort.InferenceSession(_export(net, entry, probe), opts, providers=["CPUExecutionProvider"])
            with torch.inference_mode():
                want = getattr(self.model, entry)(*probe)
            got = sess.run(None, {k: v.numpy() for k, v in zip(INPUT_NAMES, probe, strict=True)})
            diff = max(float(np.max(np.abs(w.numpy() - g))) for w, g in zip(want, got, strict=True))
            if not diff <= PROBE_TOLERANCE:
                raise CheckpointError(
                    f"{self.where}: its ONNX export's {entry} differs from the TorchScript module by {diff:.3g} "
                    f"(> {PROBE_TOLERANCE}); use backend=torchscript"
                )
            self._sessions[entry] = sess
        return self._sessions[entry]

    def _run(self, entry: str, inputs) -> tuple[torch.Tensor, ...]:
        feed = {k: v.numpy() for k, v in zip(INPUT_NAMES, inputs, strict=True)}
        return tuple(torch.from_numpy(o) for o in self._session(entry).run(None, feed))

    def __call__(self, hist, nbrs, nbr_batch, nbr_cell) -> tuple[torch.Tensor, ...]:
        return self._run("forward", (hist, nbrs, nbr_batch, nbr_cell))

    def predict_modes(self, hist, nbrs, nbr_batch, nbr_cell) -> tuple[torch.Tensor, ...]:
        return self._run("predict_modes", (hist, nbrs, nbr_batch, nbr_cell))


@functools.lru_cache(maxsize=8)
def _cached(path: str, mtime_ns: int, size: int, num_threads: int | None) -> OnnxCSLSTM:
    from cslstm.export import load

    model, meta = load(path)
    return OnnxCSLSTM(model, meta, num_threads, f"checkpoint '{path}'")


def onnx_backend(path: str | os.PathLike, num_threads: int | None) -> OnnxCSLSTM:
    """The :class:`OnnxCSLSTM` of the TorchScript file ``path``, shared by every predictor of this process
    on the same file (unchanged since) and thread count."""
    st = Path(path).stat()
    return _cached(str(Path(path).resolve()), st.st_mtime_ns, st.st_size, num_threads)
