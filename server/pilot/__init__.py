"""Simulated participants: pilot a protocol, screen a map and load the server before recruiting."""
