"""Operator tools: router, monitor, echo, e-stop."""
