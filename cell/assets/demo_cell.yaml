# The bundled demo cell: a Nextage Open, a table in front of it, and two parts in the spirit of the paper's Fig. 2.
# Frames: W = WAIST (x forward, y left, z up); lengths in m, angles in deg unless a key says otherwise.
cell_id: demo

robot:
  urdf: nextage_open.urdf
  arms:
    right: {joints: [RARM_JOINT0, RARM_JOINT1, RARM_JOINT2, RARM_JOINT3, RARM_JOINT4, RARM_JOINT5], tip_link: RARM_JOINT5_Link}
    left: {joints: [LARM_JOINT0, LARM_JOINT1, LARM_JOINT2, LARM_JOINT3, LARM_JOINT4, LARM_JOINT5], tip_link: LARM_JOINT5_Link}
  torso_joint: CHEST_JOINT0
  free_torso: false
  # home: the Nextage goInitial pose with the hands raised 10 cm (12 cm above the table), pointing down
  rest_pose_deg: {RARM_JOINT0: 6.6, RARM_JOINT1: 1.1, RARM_JOINT2: -125.4, RARM_JOINT3: 18.2, RARM_JOINT4: 34.6, RARM_JOINT5: 3.8,
                  LARM_JOINT0: -6.6, LARM_JOINT1: 1.1, LARM_JOINT2: -125.4, LARM_JOINT3: -18.2, LARM_JOINT4: 34.6, LARM_JOINT5: -3.8}
  # conservative planning caps (MoveIt's values); the URDF carries the hrpsys hard maxima
  planning_velocity_rad_s: 1.0
  planning_acceleration_rad_s2: 1.5
  planning_jerk_rad_s3: 15.0

# The NXO hand's real stroke is not published: this 0-85 mm parallel gripper is an assumption (README).
gripper:
  max_opening_m: 0.085
  finger_length_m: 0.040
  open_time_s: 0.5
  close_time_s: 0.5

table:
  height_m: -0.15          # table top in W: 0.82 m above the floor (WAIST is 0.97 m up)
  x_range_m: [0.15, 0.85]
  y_range_m: [-0.6, 0.6]

parts:
  block:                   # A: 90 x 70 x 50 mm block with a 28 x 28 mm pocket, 30 mm deep
    mesh: parts/block.stl
    units: mm
    density_kg_m3: 1200
    initial_pose: {xyz_m: [0.40, -0.25, -0.15], rpy_deg: [0, 0, 20.0535]}
    # ArUco markers (perception.dictionary): X_PM as {xyz_m, rpy_deg} in the part frame (bottom-face centre),
    # marker frame x right, y up, z out of the face; size_m is the black square's side
    markers:                 # two on the top beside the pocket, one per side face
      - {id: 0, size_m: 0.0232, xyz_m: [0.0295, 0.0, 0.05], rpy_deg: [0, 0, 0]}
      - {id: 1, size_m: 0.0232, xyz_m: [-0.0295, 0.0, 0.05], rpy_deg: [0, 0, 0]}
      - {id: 2, size_m: 0.036, xyz_m: [0.045, 0.0, 0.025], rpy_deg: [90, 0, 90]}
      - {id: 3, size_m: 0.036, xyz_m: [-0.045, 0.0, 0.025], rpy_deg: [90, 0, -90]}
      - {id: 4, size_m: 0.036, xyz_m: [0.0, 0.035, 0.025], rpy_deg: [90, 0, 180]}
      - {id: 5, size_m: 0.036, xyz_m: [0.0, -0.035, 0.025], rpy_deg: [90, 0, 0]}
  peg:                     # B: 60 x 40 x 32 mm cap on a 24 x 24 x 25 mm peg, lying on its side
    mesh: parts/peg.stl
    units: mm
    density_kg_m3: 1200
    initial_pose: {xyz_m: [0.42, 0.22, -0.12], rpy_deg: [14.3239, -90, 0]}   # needs a regrasp
    markers:                 # one on the cap top, one per cap side
      - {id: 10, size_m: 0.030, xyz_m: [0.0, 0.0, 0.057], rpy_deg: [0, 0, 0]}
      - {id: 11, size_m: 0.024, xyz_m: [0.03, 0.0, 0.041], rpy_deg: [90, 0, 90]}
      - {id: 12, size_m: 0.024, xyz_m: [-0.03, 0.0, 0.041], rpy_deg: [90, 0, -90]}
      - {id: 13, size_m: 0.024, xyz_m: [0.0, 0.02, 0.041], rpy_deg: [90, 0, 180]}
      - {id: 14, size_m: 0.024, xyz_m: [0.0, -0.02, 0.041], rpy_deg: [90, 0, 0]}

assembly:
  position_xy_m: [0.45, 0.0]
  retract_distance_m: 0.05
  relative_pose: {xyz_m: [0.0, 0.0, 0.025], rpy_deg: [0, 0, 0]}   # CAD value; `cell teach` writes teach.yaml
  teach_file: teach.yaml

regrasp:
  positions_xy_m: [[0.40, -0.16], [0.40, 0.16]]   # one spot on each arm's side, clear of the assembly position
  yaw_count: 8

planning:
  seed: 0
  time_limit_s: 30
  clearance_m: 0.01
  approach_distance_m: 0.06
  lift_distance_m: 0.08

timing:
  control_rate_hz: 200
  insertion_speed_m_s: 0.05

# Vision: ArUco markers on the parts (parts.<name>.markers), the camera model and pose from calibration's files.
perception:
  dictionary: DICT_4X4_50
  corner_refinement: model         # blurred bit-pattern fit from edge lines (docs/perception.md); edge | none | subpix | contour | apriltag
  quiet_zone_frac: 0.1667          # white margin around each marker, fraction of size_m (one bit)
  camera_file: calibration/camera.yaml          # ROS camera_info YAML: `cell calibrate intrinsics` writes it
  extrinsics_file: calibration/extrinsics.yaml  # X_WC: `cell calibrate extrinsics` writes it
  X_WC: {xyz_m: [0.05, 0.0, 0.45], rpy_deg: [-146.30993, 0, -90]}   # used only if the extrinsics file is absent
  image_topic: /camera/image_raw/compressed
  info_topic: /camera/camera_info
  max_frames: 20
  # board lying face up on the table, centred at (0.45, 0); pose = X_WM of the board frame (outer top-left
  # chessboard corner, x right, y down, z into the board), its x along -y_W
  table_board:
    board: charuco:9x7:0.04:0.03:DICT_5X5_100
    pose: {xyz_m: [0.59, 0.18, -0.1499], rpy_deg: [180, 0, -90]}
  # board for `calibrate extrinsics --method handeye`: a 5x4 ChArUco plate held in the right gripper (its plane
  # normal to the closing axis y_G, the pattern starting 15 mm beyond the TCP along z_G, board z_M = y_G), so
  # the fingers never cover the pattern. The nominal hand pose puts the board centre at (0.40, -0.15, 0.02),
  # facing the head camera; its 14 targets (tilts <= 20 deg about the board centre, shifts <= 3 cm) are checked
  # in tests/cell/test_handeye_robot.py: reachable without the IK half turn, collision-free, board in view and
  # >= 4 cm above the table.
  hand_board:
    board: charuco:5x4:0.03:0.022:DICT_5X5_100
    arm: right
    mount: {xyz_m: [-0.06, 0.0, 0.015], rpy_deg: [-90, -90, 0]}
    nominal_hand_pose: {xyz_m: [0.3822, -0.2166, 0.0779], rpy_deg: [-139.8, -32.7, 17.5]}
    n_poses: 14
    max_tilt_deg: 20
    max_shift_m: 0.03
  # the demo's simulated head camera (truth for `--source synthetic` and scripts/make_test_data.py,
  # scripts/make_calibration.py): 0.72 m from the table centre, looking forward-down 34 deg from vertical
  synthetic:
    frame_id: demo_camera
    width: 1280
    height: 720
    K: [[1000.0, 0.0, 639.5], [0.0, 1000.0, 359.5], [0.0, 0.0, 1.0]]
    dist: [0.0, 0.0, 0.0, 0.0, 0.0]
    X_WC: {xyz_m: [0.05, 0.0, 0.45], rpy_deg: [-146.30993, 0, -90]}
    blur_px: 0.7
    noise_dn: 3.0

driver:
  backend: mock
  time_factor: 1.0
