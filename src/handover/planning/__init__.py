"""Handover planning: location from the hands (eq. 12-17), leader choice, Algorithm 1."""
