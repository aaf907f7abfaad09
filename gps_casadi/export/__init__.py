"""Standalone C exports of a trained run (``gps-casadi export-c``)."""

from .c_initializer import ExportResult, export_c, load_run

__all__ = ["ExportResult", "export_c", "load_run"]
