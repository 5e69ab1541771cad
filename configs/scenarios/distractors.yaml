# Look-alikes around the moving photographed object: a recoloured copy, a rotated copy, a cat photo, AprilTags.
description: coffee-cup target on a slow line path among look-alikes (recoloured and rotated cups, chelsea, tags 1 and 2); colour camera
ground: {texture: gravel, tile_m: 3.0, extent_m: 100.0}
target:
  kind: photo
  photo: coffee
  size_m: 0.5
  face_motion: true
  motion: {kind: line, center: [0.0, 0.0], heading_deg: 90.0, speed_m_s: 0.3, length_m: 4.0}
distractors:
  - {kind: photo, photo: coffee, size_m: 0.5, hue_shift_deg: 90.0, motion: {center: [1.2, -1.0]}}
  - {kind: photo, photo: coffee, size_m: 0.5, yaw_deg: 135.0, motion: {center: [-1.2, 1.5]}}
  - {kind: photo, photo: chelsea, size_m: 0.6, motion: {center: [1.3, 2.2]}}
  - {kind: apriltag, tag_id: 1, size_m: 0.6, motion: {center: [-1.3, -2.0]}}
  - {kind: apriltag, tag_id: 2, size_m: 0.6, yaw_deg: 45.0, motion: {kind: circle, center: [0.0, 0.0], radius_m: 2.2, speed_m_s: 0.2}}
camera: {width: 640, height: 480, hfov_deg: 70.0, tilt_deg: -90.0, grayscale: false, noise_std: 2.0}
vehicle: {params: {MIS_TAKEOFF_ALT: 5.0}}
