# A fast target (issue 13): the robot drives a closed loop of waypoints at up to 1.5 m/s, accelerating and
# braking at 1.5 m/s^2, standing 1 s at each corner and turning there by 100-155 deg. The drone keeps its
# limits (the GCS's flight.max_horizontal_m_s, 2 m/s by default). Wind: a light breeze with gusts.
description: photographed object on a 6-corner loop at up to 1.5 m/s (1.5 m/s^2), 1 s stops and sharp turns at the corners; light wind with gusts
ground: {texture: grass, tile_m: 4.0, extent_m: 100.0}
target:
  kind: photo
  photo: coffee
  size_m: 0.5
  face_motion: true
  motion: {kind: polyline, center: [0.0, 0.0], speed_m_s: 1.5, accel_m_s2: 1.5, stop_s: 1.0, points: [[-4.0, -2.0], [4.0, -2.0], [0.0, 1.0], [4.0, 3.0], [-4.0, 3.0], [-1.0, 0.5]]}
camera: {width: 640, height: 480, hfov_deg: 70.0, tilt_deg: -90.0, grayscale: true, noise_std: 2.0}
vehicle:
  params: {MIS_TAKEOFF_ALT: 5.0}
  wind: {mean_ned_m_s: [1.0, 1.5, 0.0], gust_std_m_s: 1.0, gust_tau_s: 2.0, seed: 3}
