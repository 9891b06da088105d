"""Learning: SemanticKITTI-layout datasets, a small range-image segmentation network, training
and ONNX export (paper 003 §3.3, §4.2).

Only :mod:`.model`, :mod:`.train` and :mod:`.export` import torch (the ``learn`` extra);
:mod:`.range_projection`, :mod:`.dataset` and :mod:`.simdata` are numpy-only, so inference
(:mod:`mapweave.perception.point_segmenter`, onnxruntime) never needs torch.
"""
