# TAR GCS defaults (every value here is also the built-in default; env TAR_GCS_<SECTION>__<FIELD> overrides).
server:
  host: 127.0.0.1
  port: 8000
  viser_host: 127.0.0.1  # the 3D view has no token: loopback only
  viser_port: 8081
connection:
  video_url: rtsp://127.0.0.1:8554/live
  # a vehicle on the network: udpin://0.0.0.0:14540 (or the interface address it sends to)
  mavlink_url: udpin://127.0.0.1:14540
  truth_url: null
