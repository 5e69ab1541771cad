description: turtle_sine plus a brick panel 2 m above ground sweeping across the line of sight (6 s every 15 s from t=8 s; the target is covered about 3 s of each)
ground: {texture: grass, tile_m: 4.0, extent_m: 100.0}
target:
  kind: photo
  photo: coffee
  size_m: 0.5
  face_motion: true
  motion: {kind: sine, center: [0.0, 0.0], heading_deg: 0.0, speed_m_s: 0.4, length_m: 12.0, amplitude_m: 1.5, wavelength_m: 6.0}
occluders:
  - {size_m: [2.0, 2.0], height_m: 2.0, texture: brick, anchor: line_of_sight, start_s: 8.0, period_s: 15.0, sweep_s: 6.0, travel_m: 4.0, direction_deg: 90.0}
camera: {width: 640, height: 480, hfov_deg: 70.0, tilt_deg: -90.0, grayscale: true, noise_std: 2.0}
vehicle: {params: {MIS_TAKEOFF_ALT: 5.0}}
