"""Flight side: vehicle (MAVSDK), servoing and the offboard session. Knows nothing of vision or web."""
