"""Interoperability: URDF import and export, toolpaths."""
