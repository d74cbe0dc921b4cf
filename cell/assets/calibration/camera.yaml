image_width: 1280
image_height: 720
camera_name: demo_camera
camera_matrix:
  rows: 3
  cols: 3
  data: [999.1335111062842, 0.0, 639.2410432783955, 0.0, 999.0310042924413, 359.7222490333414,
    0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.0016672469790575267, 0.0033747222932777403, 2.394397051000171e-05, -8.677870886216191e-05,
    0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [999.1335111062842, 0.0, 639.2410432783955, 0.0, 0.0, 999.0310042924413, 359.7222490333414,
    0.0, 0.0, 0.0, 1.0, 0.0]
