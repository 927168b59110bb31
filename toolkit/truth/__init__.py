"""Change ground truth per live image: from data (registration + height differencing) and exact from the simulator."""
