"""The simulated actuator: the two-mass SEA plant, the in-process closed loop, the
plant node, the simulated CAN module and CiA 402 drive, and the bring-up of the
simulated graph."""
