"""The segmentation sources by name: ``mapping.segmentation.source`` -> a SegmentationSource.

:data:`SOURCES` holds a builder per name (``labels``:
:class:`.segmentation_source.LabelImageSource`, ``onnx``:
:class:`.image_segmenter.OnnxImageSegmenter`); :func:`register_source` adds one and
:func:`source_from_config` builds the configured one. The table sits above the interface and
its implementations (the ONNX segmenter subclasses the interface, the table names the
segmenter), so neither of those modules imports the other back.
"""

from __future__ import annotations

from collections.abc import Callable

from mapweave.errors import ConfigError
from mapweave.perception.segmentation_source import LabelImageSource, SegmentationSource

SOURCES: dict[str, Callable[..., SegmentationSource]] = {}


def register_source(name: str, builder: Callable[..., SegmentationSource]) -> None:
    """Make a source available to :func:`source_from_config` (``builder(section, C)``)."""
    SOURCES[name] = builder


def _label_source(section, num_classes: int) -> SegmentationSource:
    return LabelImageSource(
        num_classes, error_rate=section.error_rate, confidence=section.confidence, seed=section.seed
    )


register_source("labels", _label_source)


def _onnx_source(section, num_classes: int) -> SegmentationSource:
    """An ONNX image segmenter (:mod:`.image_segmenter`): ``section.model`` is a shipped
    name (``urban``) or a path, ``section.label_map`` its channel names file."""
    from mapweave.perception.image_segmenter import OnnxImageSegmenter

    if not section.model or section.model == "auto":
        raise ConfigError(
            "mapping.segmentation.model: the onnx source needs a model (a shipped name: "
            "urban, garage, or an .onnx path with a label_map file; 'auto' is resolved by the "
            "mapping pipeline from the scene's label set)"
        )
    return OnnxImageSegmenter(
        section.model,
        label_map=section.label_map,
        num_classes=num_classes,
        threads=getattr(section, "threads", 2),
    )


register_source("onnx", _onnx_source)


def source_from_config(cfg) -> SegmentationSource:
    """The source named by ``mapping.segmentation.source`` (MapweaveConfig or MappingConfig)."""
    mapping = getattr(cfg, "mapping", cfg)
    section = mapping.segmentation
    try:
        builder = SOURCES[section.source]
    except KeyError:
        raise ConfigError(
            f"mapping.segmentation.source: unknown source {section.source!r} "
            f"(known: {', '.join(sorted(SOURCES))})"
        ) from None
    return builder(section, mapping.num_classes)
