"""Ground-side processes: the ground station, the recorder and replay front ends."""
