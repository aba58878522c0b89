"""What every uavlink process shares: UDP addresses, free loopback ports, stop signals,
a UDP receive loop, the pacing clock of a process loop, and the lifeline that ends a child
with its launcher."""
