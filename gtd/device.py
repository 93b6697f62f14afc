"""The one ``--device`` resolver of gtd's commands (grammar: :func:`gfie.command.device_spec`).

:func:`torch_device` gives the torch device of a spec; :func:`onnx_device` the ONNX Runtime
device (``"cpu"``, ``"cuda"`` or ``"cuda:N"``, mapped to its execution providers by
:func:`onnx_providers`). BlazePose's LiteRT models run on the CPU whatever the spec.
"""

from __future__ import annotations

import argparse

import torch

from gfie.command import device_spec


class DeviceError(ValueError):
    """A ``--device`` that is not usable here (one line)."""


def _spec(name: str) -> str:
    try:
        return device_spec(str(name))
    except argparse.ArgumentTypeError as e:
        raise DeviceError(f"--device: {e}") from None


def torch_device(name: str) -> torch.device:
    """``--device`` as a torch device: auto (CUDA when available, else CPU), cpu, cuda or cuda:N,
    checked to exist here."""
    spec = _spec(name)
    if spec == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(spec)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise DeviceError(f"--device {name}: CUDA is not available on this machine (use --device cpu)")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise DeviceError(f"--device {name}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    return dev


def onnx_cuda_available() -> bool:
    """Whether the installed ONNX Runtime offers the CUDA execution provider (onnxruntime-gpu);
    False without ONNX Runtime (the command that needs it says how to install it)."""
    try:
        import onnxruntime
    except ImportError:
        return False
    return "CUDAExecutionProvider" in onnxruntime.get_available_providers()


def onnx_device(name: str, cuda_available: bool | None = None) -> str:
    """``--device`` for ONNX Runtime: cpu, cuda or cuda:N; auto is cuda when the installed ONNX
    Runtime offers its CUDA provider (onnxruntime-gpu) and torch sees a GPU, else cpu.
    cuda_available: whether the CUDA provider is offered (None: ask ONNX Runtime)."""
    spec = _spec(name)
    if spec != "auto":
        return spec
    if not torch.cuda.is_available():
        return "cpu"
    if cuda_available is None:
        cuda_available = onnx_cuda_available()
    return "cuda" if cuda_available else "cpu"


def onnx_providers(name: str, available: list[str]) -> list:
    """The ONNX Runtime providers of an :func:`onnx_device` (``available``: what the installed
    ONNX Runtime offers). Raises DeviceError when CUDA is asked for and not offered."""
    spec = _spec(name)
    if spec == "auto":
        spec = "cuda" if "CUDAExecutionProvider" in available and torch.cuda.is_available() else "cpu"
    if spec == "cpu":
        return ["CPUExecutionProvider"]
    if "CUDAExecutionProvider" not in available:
        raise DeviceError(f"--device {name} needs onnxruntime-gpu (pip uninstall onnxruntime; pip install "
                          f"onnxruntime-gpu); this ONNX Runtime offers {', '.join(available)}")
    index = int(spec.split(":")[1]) if ":" in spec else 0
    cuda = ("CUDAExecutionProvider", {"device_id": index}) if index else "CUDAExecutionProvider"
    return [cuda, "CPUExecutionProvider"]
