"""The robots' minds: pure control laws (geometry, trajectory, laws) and the agent process."""
