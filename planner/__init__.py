"""Lidar fusion, free space and the multi-hypothesis arc planner of the ATLASCAR2 thesis."""
