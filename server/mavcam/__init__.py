"""The station as a MAVLink camera: QGroundControl's click-to-track drives our tracker."""
