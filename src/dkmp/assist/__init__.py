"""The assistance: one assisted surgery, simulated trials, the rating, teleoperation."""
