# Demo perception setup: marker layout of the two demo parts and the demo camera (issue 6).
#
# Schema (all lengths in metres, angles in radians; rpy_rad is fixed-axis roll-pitch-yaw as in URDF/ROS,
# R = Rz(yaw) @ Ry(pitch) @ Rx(roll), i.e. scipy Rotation.from_euler("xyz", rpy)):
#   dictionary:          OpenCV predefined ArUco dictionary name
#   corner_refinement:   none | subpix | contour | apriltag | edge   (edge: unbiased edge-line fit, perception/markers.py)
#   quiet_zone_frac:     white margin around each marker's black square, as a fraction of size_m (for rendering)
#   camera:              width, height [px]; K (3x3, px); dist (OpenCV plumb-bob k1 k2 p1 p2 k3);
#                        frame_id; X_WC: {xyz_m, rpy_rad} camera (z forward, x right, y down) in the robot frame W
#   table_z_m:           height of the table top in W
#   parts: <name>:       list of markers {id, size_m (black square side), xyz_m, rpy_rad}: X_PM of the marker
#                        frame M (x right, y up, z out of the marker) in the part frame P (bottom-face centre)
dictionary: DICT_4X4_50
corner_refinement: edge
quiet_zone_frac: 0.1667
table_z_m: -0.15
camera:
  frame_id: demo_camera
  width: 1280
  height: 720
  K: [[1000.0, 0.0, 639.5], [0.0, 1000.0, 359.5], [0.0, 0.0, 1.0]]
  dist: [0.0, 0.0, 0.0, 0.0, 0.0]
  # 0.72 m from the table centre (0.45, 0, -0.15), like a head camera looking forward-down 34 deg from vertical
  X_WC: {xyz_m: [0.05, 0.0, 0.45], rpy_rad: [-2.55359, 0.0, -1.570796]}
parts:
  block:   # 90 x 70 x 50 mm, pocket 28 x 28 in the top: two top markers beside the pocket, one per side face
    - {id: 0, size_m: 0.022, xyz_m: [0.0295, 0.0, 0.05], rpy_rad: [0.0, 0.0, 0.0]}
    - {id: 1, size_m: 0.022, xyz_m: [-0.0295, 0.0, 0.05], rpy_rad: [0.0, 0.0, 0.0]}
    - {id: 2, size_m: 0.036, xyz_m: [0.045, 0.0, 0.025], rpy_rad: [1.570796, 0.0, 1.570796]}
    - {id: 3, size_m: 0.036, xyz_m: [-0.045, 0.0, 0.025], rpy_rad: [1.570796, 0.0, -1.570796]}
    - {id: 4, size_m: 0.036, xyz_m: [0.0, 0.035, 0.025], rpy_rad: [1.570796, 0.0, 3.141593]}
    - {id: 5, size_m: 0.036, xyz_m: [0.0, -0.035, 0.025], rpy_rad: [1.570796, 0.0, 0.0]}
  peg:     # 60 x 40 x 20 mm cap over a 24 x 24 x 25 mm peg: one marker on the cap top, one per cap side
    - {id: 10, size_m: 0.028, xyz_m: [0.0, 0.0, 0.045], rpy_rad: [0.0, 0.0, 0.0]}
    - {id: 11, size_m: 0.015, xyz_m: [0.03, 0.0, 0.035], rpy_rad: [1.570796, 0.0, 1.570796]}
    - {id: 12, size_m: 0.015, xyz_m: [-0.03, 0.0, 0.035], rpy_rad: [1.570796, 0.0, -1.570796]}
    - {id: 13, size_m: 0.015, xyz_m: [0.0, 0.02, 0.035], rpy_rad: [1.570796, 0.0, 3.141593]}
    - {id: 14, size_m: 0.015, xyz_m: [0.0, -0.02, 0.035], rpy_rad: [1.570796, 0.0, 0.0]}
