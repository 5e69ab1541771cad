description: photographed object on a figure-8 (half-width 4 m) at 0.5 m/s; colour camera
ground: {texture: gravel, tile_m: 3.0, extent_m: 100.0}
target:
  kind: photo
  photo: coffee
  size_m: 0.5
  face_motion: true
  motion: {kind: figure8, center: [0.0, 0.0], amplitude_m: 4.0, speed_m_s: 0.5, heading_deg: 0.0}
camera: {width: 640, height: 480, hfov_deg: 70.0, tilt_deg: -90.0, grayscale: false, noise_std: 2.0}
vehicle: {params: {MIS_TAKEOFF_ALT: 5.0}}
