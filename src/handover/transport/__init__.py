"""Zenoh transport: session settings, the typed bus, the service runtime."""
