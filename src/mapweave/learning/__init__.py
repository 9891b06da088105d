"""Learning: SemanticKITTI-layout datasets, the segmentation and detection networks, one
training loop, simulator training data and ONNX export (paper 003 §3.3, §4.2).

Only the networks (:mod:`.model`, :mod:`.detector_model`), the loop (:mod:`.fit`), the trainers
and the exporters import torch (the ``learn`` extra); the datasets and the simulator data
writers (:mod:`.dataset`, :mod:`.simflights`, :mod:`.simdata`, :mod:`.imageseg_data`,
:mod:`.detector_data`) are numpy-only, so inference (:mod:`mapweave.perception`,
onnxruntime) never needs torch. The commands are ``mapweave train-seg``, ``train-seg-data``,
``train-imageseg`` and ``train-detector``.
"""

from mapweave.errors import InputError


def require_torch(command: str) -> None:
    """InputError (exit 2) naming ``command`` and the ``learn`` extra when torch is missing;
    called before any work, so a user without torch learns it at once."""
    try:
        import torch  # noqa: F401
    except ImportError as e:
        raise InputError(f"{command} needs torch (pip install 'mapweave[learn]'): {e}") from e
