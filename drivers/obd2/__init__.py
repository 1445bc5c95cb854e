"""The vehicle bus: i-MiEV broadcast CAN frames (DBC) and OBD-II over ISO 15765-4."""
