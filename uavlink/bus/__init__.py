"""The Zenoh bus: sessions, key expressions, payload types and the lockstep clock protocol.

Reference: docs/reference/zenoh-keys.md (keys and payloads) and docs/swarm.md (the tick).
"""
