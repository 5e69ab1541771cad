# Look-alikes (issue 13): three robots of the target's model (the same photographed object, recoloured by
# 10-20 deg of hue, invisible to this grey camera) cross the target's path and pass within a metre of it.
# Closest approaches, centre to centre (tests/sim/test_scenarios_hard.py checks them): the head-on robot
# (id 0) 0.65 m at t=0.7, 29.3, 60.7, 89.3 s; the crossing robots 0.76 m, id 1 at t=5.8, 20.8, 65.8,
# 80.8 s and id 2 at t=35.8, 50.8, 95.8, 110.8 s (the paths repeat every 60 s). Wind: a light breeze
# with gusts.
description: turtle_sine plus three look-alike robots (same photo, grey camera) crossing its path, each passing within 0.8 m of it every 15-30 s; light wind with gusts
ground: {texture: grass, tile_m: 4.0, extent_m: 100.0}
target:
  kind: photo
  photo: coffee
  size_m: 0.5
  face_motion: true
  motion: {kind: sine, center: [0.0, 0.0], heading_deg: 0.0, speed_m_s: 0.4, length_m: 12.0, amplitude_m: 1.5, wavelength_m: 6.0}
distractors:
  # the same sine path driven the other way, 1.2 m to the east: meets the target head-on
  - {kind: photo, photo: coffee, size_m: 0.5, face_motion: true, hue_shift_deg: 10.0, motion: {kind: sine, center: [0.0, 1.2], heading_deg: 180.0, speed_m_s: 0.4, length_m: 12.0, amplitude_m: 1.5, wavelength_m: 6.0}}
  # east-west crossers over the target's axis at n = +3 m and n = -3 m
  - {kind: photo, photo: coffee, size_m: 0.5, face_motion: true, hue_shift_deg: 20.0, motion: {kind: line, center: [3.0, 0.0], heading_deg: 90.0, speed_m_s: 0.4, length_m: 6.0, phase_s: -2.5}}
  - {kind: photo, photo: coffee, size_m: 0.5, face_motion: true, hue_shift_deg: -15.0, motion: {kind: line, center: [-3.0, 0.0], heading_deg: 270.0, speed_m_s: 0.4, length_m: 6.0, phase_s: -2.5}}
camera: {width: 640, height: 480, hfov_deg: 70.0, tilt_deg: -90.0, grayscale: true, noise_std: 2.0}
vehicle:
  params: {MIS_TAKEOFF_ALT: 5.0}
  wind: {mean_ned_m_s: [1.0, 1.5, 0.0], gust_std_m_s: 1.0, gust_tau_s: 2.0, seed: 1}
