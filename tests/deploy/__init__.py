"""Deployment tests: systemd units, zenoh configs, and the cell across network namespaces."""
