"""MAVLink 2 over UDP with mavutil-style URLs, shared by the simulator's vehicle and the GCS's camera
component (neither imports the other)."""
