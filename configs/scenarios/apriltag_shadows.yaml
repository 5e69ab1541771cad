# Light changes (issue 13): cloud shadows drift over the scene and a sun/shade boundary sweeps across it,
# so the target and the ground go between full sun and x0.4 of it (never darker: min_brightness); the
# camera's auto-exposure follows with its lag (SensorSpec.ae_tau_s), longer exposures bring more blur
# and more gain more noise. Wind: a light breeze with gusts.
description: apriltag_sine under drifting cloud shadows (x0.4 at their centres) and a shade edge sweeping 10 m east-west at 0.5 m/s (x0.45 beyond it); light wind with gusts
ground: {texture: grass, tile_m: 4.0, extent_m: 100.0}
target:
  kind: apriltag
  tag_id: 0
  size_m: 0.6
  motion: {kind: sine, center: [0.0, 0.0], heading_deg: 0.0, speed_m_s: 0.4, length_m: 12.0, amplitude_m: 1.5, wavelength_m: 6.0}
lighting:
  clouds: {count: 6, size_m: 2.0, period_m: 24.0, speed_m_s: 0.8, direction_deg: 60.0, brightness: 0.4, seed: 3}
  shade: {center: [0.0, 0.0], direction_deg: 90.0, travel_m: 10.0, speed_m_s: 0.5, softness_m: 0.5, brightness: 0.45}
  min_brightness: 0.4
camera: {width: 640, height: 480, hfov_deg: 70.0, tilt_deg: -90.0, grayscale: true, noise_std: 2.0}
vehicle:
  params: {MIS_TAKEOFF_ALT: 5.0}
  wind: {mean_ned_m_s: [1.0, 1.5, 0.0], gust_std_m_s: 1.0, gust_tau_s: 2.0, seed: 2}
