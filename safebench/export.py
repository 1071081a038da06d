"""Exporting a policy written in torch as one self-contained ONNX file the scorer accepts.

The exporter of recent torch defaults to the dynamo path, which needs
``onnxscript`` and writes large weights as *external data* beside the graph;
the scorer reads one file and never follows external data. The TorchScript
exporter (``torch.onnx.export(..., dynamo=False)``) into a byte buffer keeps
every initializer inside the file. :func:`torch_to_onnx` does that, names the
input ``obs`` and the output ``action`` (the names the scorer looks for), and
makes the batch dimension symbolic.

Usage (on the submitter's machine)::

    from safebench.export import torch_to_onnx
    torch_to_onnx(actor, obs_dim=17, path="my-agent/HalfCheetahRun-v0.onnx")

The module must map a ``[batch, obs_dim]`` float32 observation to a
``[batch, act_dim]`` action in [-1, 1] (clip or tanh inside the module: the
scorer rejects actions outside the box), deterministically.
"""

from __future__ import annotations

import io
import os
import warnings
from pathlib import Path

ONNX_OPSET = 17


class ExportError(ValueError):
    """The module cannot be exported as a single-file ONNX policy."""


def torch_to_onnx(module, obs_dim: int, path: str | os.PathLike, opset: int = ONNX_OPSET) -> Path:
    """Write ``module`` as one self-contained ONNX file with input ``obs`` and output ``action``."""
    import onnx
    import torch

    from safebench.fileio import atomic_write_bytes

    if not isinstance(obs_dim, int) or obs_dim <= 0:
        raise ExportError(f"obs_dim must be a positive integer, got {obs_dim!r}")
    was_training = module.training
    module.eval()
    buf = io.BytesIO()
    try:
        with warnings.catch_warnings(), torch.no_grad():
            # The TorchScript exporter is deprecated in favour of dynamo, which needs onnxscript and may
            # write external data; this one writes a single file.
            warnings.simplefilter("ignore", DeprecationWarning)
            warnings.simplefilter("ignore", UserWarning)
            torch.onnx.export(
                module,
                (torch.zeros(1, obs_dim, dtype=torch.float32),),
                buf,
                input_names=["obs"],
                output_names=["action"],
                dynamic_axes={"obs": {0: "batch"}, "action": {0: "batch"}},
                opset_version=opset,
                dynamo=False,
            )
    except Exception as exc:  # torch's exporter raises many types; one readable error for the submitter
        raise ExportError(f"torch.onnx.export failed: {str(exc).splitlines()[0][:300]}") from exc
    finally:
        module.train(was_training)
    data = buf.getvalue()
    model = onnx.load_model_from_string(data)
    if any(t.data_location == onnx.TensorProto.EXTERNAL for t in model.graph.initializer):
        raise ExportError("the exported graph refers to external data; the scorer reads one file only")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, data)
    return path
