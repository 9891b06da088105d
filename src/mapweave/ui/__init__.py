"""The browser app (viser) for pose-graph correction and map-level labelling (paper 003 §3.2-3.3).

Plain, browser-free modules hold the logic: :mod:`.frames` (what is edited), :mod:`.edits`
(edit model with undo/redo), :mod:`.labels_store` (per-frame-point labels, aggregated map,
decimation), :mod:`.selection` (box/lasso/brush screen selection, filters), :mod:`.export`
(SemanticKITTI dataset, saved edits). :mod:`.app` is the thin viser layer. See docs/ui.md.
"""
