"""Evaluate: OUT/report/ (tables, plots, overlays, summary) of the fit's results folder."""
from __future__ import annotations

from pathlib import Path

import bpy

from . import _common, jobs
from .jobs import Call, JobOperator


def _results_folder(context) -> Path | None:
    s = _common.settings(context)
    return _common.folder(s.output_dir) if s is not None else None


class DEPTHPOSE_OT_evaluate(JobOperator, bpy.types.Operator):
    """Write a report of the results folder: RMSE per pose (start against fitted), model
    checks, plots, an overlay per frame and a one-page summary (Pillow pictures, no
    matplotlib needed); failed frames are listed and marked"""

    bl_idname = "depth_pose.evaluate"
    bl_label = "Evaluate"
    bl_options = {'REGISTER'}

    @classmethod
    def poll(cls, context):
        if not jobs.poll_idle(cls):
            return False
        out = _results_folder(context)
        if out is None or not (out / "results.json").is_file():
            cls.poll_message_set("Fit the poses into a results folder first (Output folder "
                                 "with results.json)")
            return False
        return True

    def start(self, context):
        from ..core.report import write_report

        capture = _common.capture_folder(context)
        if capture is not None and not (capture / "poses").is_dir():
            capture = None
        return Call(write_report, (_results_folder(context),),
                    dict(capture_dir=capture))

    def finish(self, context, rep):
        ev = rep.evaluation
        for row in ev.failed[:10]:
            self.report({'WARNING'}, f"{row.label} failed: {row.error}")
        summary = rep.root / rep.pictures["summary"]
        bpy.data.images.load(str(summary), check_existing=True).reload()
        fit = ev.mean("rmse_fit_mm")
        nums = "" if fit is None else f", RMSE {ev.mean('rmse_start_mm'):.1f} -> {fit:.1f} mm"
        self.report({'INFO'}, f"{len(ev.fitted)} of {len(ev.rows)} frames fitted{nums}; "
                              f"report in {rep.markdown} (plots: {rep.plot_engine}); "
                              f"{summary.name} loaded as an image")
        return {'FINISHED'}


classes = (DEPTHPOSE_OT_evaluate,)
register, unregister = bpy.utils.register_classes_factory(classes)
