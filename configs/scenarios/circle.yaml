description: AprilTag on a 4 m circle at 0.5 m/s; colour camera with motion blur
ground: {texture: grass, tile_m: 4.0, extent_m: 100.0}
target:
  kind: apriltag
  tag_id: 0
  size_m: 0.6
  motion: {kind: circle, center: [-4.0, 0.0], radius_m: 4.0, speed_m_s: 0.5, heading_deg: 0.0}
camera: {width: 640, height: 480, hfov_deg: 70.0, tilt_deg: -90.0, grayscale: false, noise_std: 2.0, motion_blur: true}
vehicle: {params: {MIS_TAKEOFF_ALT: 5.0}}
