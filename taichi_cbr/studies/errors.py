"""The error every study raises for bad input or a study that cannot go on."""

from __future__ import annotations

__all__ = ["StudyError"]


class StudyError(ValueError):
    """Bad input to a study (a recording, a range, settings), or a study that cannot go on; the
    message names the field or the file. Each study has its own subclass (calibration's
    :class:`~taichi_cbr.studies.calibration.CalibrationError`, the diagnosis'
    :class:`~taichi_cbr.studies.diagnosis.DiagnosisError`, the lab curve's
    :class:`~taichi_cbr.studies.lab_curve.LabCurveError`)."""
