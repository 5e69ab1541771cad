# The TAR simulation run: an AprilTag 36h11 moving in a sine pattern, seen by a black-and-white camera.
description: AprilTag 36h11 (id 0) on grass, sine path north-south at 0.4 m/s; grey camera like the paper's
ground: {texture: grass, tile_m: 4.0, extent_m: 100.0}
target:
  kind: apriltag
  tag_id: 0
  size_m: 0.6
  motion: {kind: sine, center: [0.0, 0.0], heading_deg: 0.0, speed_m_s: 0.4, length_m: 12.0, amplitude_m: 1.5, wavelength_m: 6.0}
camera: {width: 640, height: 480, hfov_deg: 70.0, tilt_deg: -90.0, grayscale: true, noise_std: 2.0}
vehicle: {params: {MIS_TAKEOFF_ALT: 5.0}}
