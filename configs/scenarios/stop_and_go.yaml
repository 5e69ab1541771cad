description: AprilTag going 4 s, standing 3 s, along a 10 m east-west line at 0.8 m/s; camera tilted 30 deg forward of straight down
ground: {texture: grass, tile_m: 4.0, extent_m: 100.0}
target:
  kind: apriltag
  tag_id: 0
  size_m: 0.6
  motion: {kind: stop_and_go, center: [0.0, 0.0], heading_deg: 90.0, speed_m_s: 0.8, length_m: 10.0, go_s: 4.0, stop_s: 3.0}
camera: {width: 640, height: 480, hfov_deg: 70.0, tilt_deg: -60.0, grayscale: true, noise_std: 2.0}
vehicle: {params: {MIS_TAKEOFF_ALT: 5.0}}
