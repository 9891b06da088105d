"""The HTML report of a run folder (layout: docs/run_folder.md).

``write_report(RUN)`` renders ``RUN/report.html``; stages record their timings and metrics with
:func:`mapweave.report.run_folder.add_stage_timing` / ``add_metrics``. A fused mission's run
folder (``fuse``, ``demo``) is made by :mod:`mapweave.report.mission_run`.
"""
