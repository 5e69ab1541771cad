# A long occlusion (issue 13): a 1.2 x 3 m panel 1 m above the ground passes between camera and target
# (anchored on the line of sight) slowly enough to hide the target for 8 s while it keeps moving at
# 0.4 m/s (3.2 m), once every 30 s from t=10 s. Wind: a light breeze with gusts.
description: turtle_sine plus a brick panel 1 m up crossing the line of sight at 0.375 m/s, hiding the target 8 s every 30 s from t=10 s while it moves on; light wind with gusts
ground: {texture: grass, tile_m: 4.0, extent_m: 100.0}
target:
  kind: photo
  photo: coffee
  size_m: 0.5
  face_motion: true
  motion: {kind: sine, center: [0.0, 0.0], heading_deg: 0.0, speed_m_s: 0.4, length_m: 12.0, amplitude_m: 1.5, wavelength_m: 6.0}
occluders:
  - {size_m: [1.2, 3.0], height_m: 1.0, texture: brick, anchor: line_of_sight, start_s: 10.0, period_s: 30.0, sweep_s: 16.0, travel_m: 6.0, direction_deg: 90.0}
camera: {width: 640, height: 480, hfov_deg: 70.0, tilt_deg: -90.0, grayscale: true, noise_std: 2.0}
vehicle:
  params: {MIS_TAKEOFF_ALT: 5.0}
  wind: {mean_ned_m_s: [1.0, 1.5, 0.0], gust_std_m_s: 1.0, gust_tau_s: 2.0, seed: 4}
