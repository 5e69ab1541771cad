# The paper's "turtle" role: a photographed object (scikit-image's coffee cup on its saucer) on a sine path.
description: photographed object (coffee cup, cut from its photo) on grass, sine path at 0.4 m/s; grey camera
ground: {texture: grass, tile_m: 4.0, extent_m: 100.0}
target:
  kind: photo
  photo: coffee
  size_m: 0.5
  face_motion: true
  motion: {kind: sine, center: [0.0, 0.0], heading_deg: 0.0, speed_m_s: 0.4, length_m: 12.0, amplitude_m: 1.5, wavelength_m: 6.0}
camera: {width: 640, height: 480, hfov_deg: 70.0, tilt_deg: -90.0, grayscale: true, noise_std: 2.0}
vehicle: {params: {MIS_TAKEOFF_ALT: 5.0}}
