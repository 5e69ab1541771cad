# The GCS against `tar-sim` on this machine: its RTSP camera, its MAVLink vehicle and its truth stream.
server:
  host: 127.0.0.1
  port: 8000
  viser_host: 127.0.0.1  # the 3D view has no token: loopback only
  viser_port: 8081
connection:
  video_url: rtsp://127.0.0.1:8554/live
  mavlink_url: udpin://127.0.0.1:14540
  truth_url: udp://127.0.0.1:14600
qgc:
  enabled: true  # the station is also a MAVLink camera: QGC on this machine (UDP 14550) can pick the target
  mavlink_url: udpout:127.0.0.1:14550
