# The stand-in's simulated camera (hippo sitl --camera render): 640x480, fx = fy = 400 px
# (77 x 62 degrees field of view), mild barrel distortion. ROS camera_info layout; calibrate
# your own camera (hippo detect --calibrate) and use its file on the vehicle.
image_width: 640
image_height: 480
camera_name: "hippo_sitl_camera"
camera_matrix:
  rows: 3
  cols: 3
  data: [400.0, 0.0, 319.5, 0.0, 400.0, 239.5, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.08, 0.01, 0.0, 0.0, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [400.0, 0.0, 319.5, 0.0, 0.0, 400.0, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0]

