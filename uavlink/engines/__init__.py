"""The two engines that fly a scenario: the batch engine (every vehicle in one process,
compiled) and the swarm launcher (one process per vehicle and agent, docs/swarm.md), with
the agent's per-tick step they share with ``uavlink verify``.
"""
