"""Service shells: subscribe, decode, call the pure core, encode, publish.

Importing this package registers every service with :mod:`handover.config`.
"""
