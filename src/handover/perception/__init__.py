"""Perception core: sensor calibration (paper III-B) and the k4abt offline-processor JSON format.

Submodules are imported explicitly (``handover.perception.calibration``,
``handover.perception.k4abt_json``) so that importing the package stays cheap.
"""
