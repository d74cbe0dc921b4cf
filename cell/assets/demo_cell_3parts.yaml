# The three-part demo cell: the demo's Nextage, table and gripper, with a plate, a spacer and a pin through both
# (meshes: scripts/make_demo_3parts.py). The pin's head makes the order matter: (plate, pin, spacer) cannot be
# assembled, (plate, spacer, pin) can. Frames and units as in demo_cell.yaml.
cell_id: demo3

robot:
  urdf: nextage_open.urdf
  arms:
    right: {joints: [RARM_JOINT0, RARM_JOINT1, RARM_JOINT2, RARM_JOINT3, RARM_JOINT4, RARM_JOINT5], tip_link: RARM_JOINT5_Link}
    left: {joints: [LARM_JOINT0, LARM_JOINT1, LARM_JOINT2, LARM_JOINT3, LARM_JOINT4, LARM_JOINT5], tip_link: LARM_JOINT5_Link}
  torso_joint: CHEST_JOINT0
  free_torso: false
  rest_pose_deg: {RARM_JOINT0: 6.6, RARM_JOINT1: 1.1, RARM_JOINT2: -125.4, RARM_JOINT3: 18.2, RARM_JOINT4: 34.6, RARM_JOINT5: 3.8,
                  LARM_JOINT0: -6.6, LARM_JOINT1: 1.1, LARM_JOINT2: -125.4, LARM_JOINT3: -18.2, LARM_JOINT4: 34.6, LARM_JOINT5: -3.8}
  planning_velocity_rad_s: 1.0
  planning_acceleration_rad_s2: 1.5
  planning_jerk_rad_s3: 15.0

gripper:
  max_opening_m: 0.085
  finger_length_m: 0.040
  open_time_s: 0.5
  close_time_s: 0.5

table:
  height_m: -0.15
  x_range_m: [0.15, 0.85]
  y_range_m: [-0.6, 0.6]

parts:
  plate:                   # the first part: its frame is the assembly frame
    mesh: parts3/plate.stl
    units: mm
    density_kg_m3: 1200
    initial_pose: {xyz_m: [0.40, -0.25, -0.15], rpy_deg: [0, 0, 20.0]}
    markers:                 # two per side face (the spacer covers the top)
      - {id: 20, size_m: 0.024, xyz_m: [0.045, -0.017, 0.0175], rpy_deg: [90, 0, 90]}
      - {id: 21, size_m: 0.024, xyz_m: [0.045, 0.017, 0.0175], rpy_deg: [90, 0, 90]}
      - {id: 22, size_m: 0.024, xyz_m: [-0.045, -0.017, 0.0175], rpy_deg: [90, 0, -90]}
      - {id: 23, size_m: 0.024, xyz_m: [-0.045, 0.017, 0.0175], rpy_deg: [90, 0, -90]}
      - {id: 24, size_m: 0.024, xyz_m: [-0.022, 0.035, 0.0175], rpy_deg: [90, 0, 180]}
      - {id: 25, size_m: 0.024, xyz_m: [0.022, 0.035, 0.0175], rpy_deg: [90, 0, 180]}
      - {id: 26, size_m: 0.024, xyz_m: [-0.022, -0.035, 0.0175], rpy_deg: [90, 0, 0]}
      - {id: 27, size_m: 0.024, xyz_m: [0.022, -0.035, 0.0175], rpy_deg: [90, 0, 0]}
  spacer:
    mesh: parts3/spacer.stl
    units: mm
    density_kg_m3: 1200
    initial_pose: {xyz_m: [0.40, 0.25, -0.15], rpy_deg: [0, 0, -15.0]}
    markers:                 # two per side face
      - {id: 30, size_m: 0.016, xyz_m: [0.028, -0.013, 0.0125], rpy_deg: [90, 0, 90]}
      - {id: 31, size_m: 0.016, xyz_m: [0.028, 0.013, 0.0125], rpy_deg: [90, 0, 90]}
      - {id: 32, size_m: 0.016, xyz_m: [-0.028, -0.013, 0.0125], rpy_deg: [90, 0, -90]}
      - {id: 33, size_m: 0.016, xyz_m: [-0.028, 0.013, 0.0125], rpy_deg: [90, 0, -90]}
      - {id: 34, size_m: 0.016, xyz_m: [-0.013, 0.028, 0.0125], rpy_deg: [90, 0, 180]}
      - {id: 35, size_m: 0.016, xyz_m: [0.013, 0.028, 0.0125], rpy_deg: [90, 0, 180]}
      - {id: 36, size_m: 0.016, xyz_m: [-0.013, -0.028, 0.0125], rpy_deg: [90, 0, 0]}
      - {id: 37, size_m: 0.016, xyz_m: [0.013, -0.028, 0.0125], rpy_deg: [90, 0, 0]}
  pin:
    mesh: parts3/pin.stl
    units: mm
    density_kg_m3: 1200
    initial_pose: {xyz_m: [0.55, 0.18, -0.15], rpy_deg: [0, 0, 30.0]}
    markers:                 # on the head: its top and its four sides
      - {id: 40, size_m: 0.022, xyz_m: [0.0, 0.0, 0.075], rpy_deg: [0, 0, 0]}
      - {id: 41, size_m: 0.018, xyz_m: [0.015, 0.0, 0.0625], rpy_deg: [90, 0, 90]}
      - {id: 42, size_m: 0.018, xyz_m: [-0.015, 0.0, 0.0625], rpy_deg: [90, 0, -90]}
      - {id: 43, size_m: 0.018, xyz_m: [0.0, 0.015, 0.0625], rpy_deg: [90, 0, 180]}
      - {id: 44, size_m: 0.018, xyz_m: [0.0, -0.015, 0.0625], rpy_deg: [90, 0, 0]}

assembly:
  position_xy_m: [0.45, 0.0]
  retract_distance_m: 0.07   # the pin's shaft (50 mm) must clear the spacer before its straight insertion
  poses:                     # CAD values, relative to the plate
    spacer: {xyz_m: [0.0, 0.0, 0.035], rpy_deg: [0, 0, 0]}
    pin: {xyz_m: [0.0, 0.0, 0.010], rpy_deg: [0, 0, 0]}
  teach_file: teach3.yaml    # `cell teach` writes every part's taught pose here; it wins over the CAD values

regrasp:
  positions_xy_m: [[0.40, -0.16], [0.40, 0.16]]
  yaw_count: 8

planning:
  seed: 0
  time_limit_s: 120
  clearance_m: 0.01
  approach_distance_m: 0.06
  lift_distance_m: 0.08

timing:
  control_rate_hz: 200
  insertion_speed_m_s: 0.05

# Vision as in demo_cell.yaml: ArUco markers on the parts, the demo's camera files and simulated head camera.
perception:
  dictionary: DICT_4X4_50
  corner_refinement: model
  quiet_zone_frac: 0.1667
  camera_file: calibration/camera.yaml
  extrinsics_file: calibration/extrinsics.yaml
  X_WC: {xyz_m: [0.05, 0.0, 0.45], rpy_deg: [-146.30993, 0, -90]}
  max_frames: 20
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
