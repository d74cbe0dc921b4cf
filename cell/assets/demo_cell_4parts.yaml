# The four-part benchmark cell (benchmarks/bench_sequence.py): a bar with a hole and a pocket, the spacer and pin of
# the three-part demo over the hole and a capped peg in the pocket (meshes: scripts/make_sequence_parts.py).
# Three orders can be assembled (the peg anywhere after the bar, the spacer before the pin).
cell_id: demo4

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
  bar:                     # the first part: its frame is the assembly frame
    mesh: parts4/bar.stl
    units: mm
    density_kg_m3: 1200
    initial_pose: {xyz_m: [0.40, -0.27, -0.15], rpy_deg: [0, 0, 0.0]}
  spacer:
    mesh: parts4/spacer.stl
    units: mm
    density_kg_m3: 1200
    initial_pose: {xyz_m: [0.40, 0.25, -0.15], rpy_deg: [0, 0, -15.0]}
  pin:
    mesh: parts4/pin.stl
    units: mm
    density_kg_m3: 1200
    initial_pose: {xyz_m: [0.55, 0.18, -0.15], rpy_deg: [0, 0, 30.0]}
  peg:
    mesh: parts4/peg.stl
    units: mm
    density_kg_m3: 1200
    initial_pose: {xyz_m: [0.55, -0.16, -0.15], rpy_deg: [0, 0, 10.0]}

assembly:
  position_xy_m: [0.45, 0.0]
  retract_distance_m: 0.07
  poses:                     # CAD values, relative to the bar
    spacer: {xyz_m: [-0.040, 0.0, 0.035], rpy_deg: [0, 0, 0]}
    pin: {xyz_m: [-0.040, 0.0, 0.010], rpy_deg: [0, 0, 0]}
    peg: {xyz_m: [0.040, 0.0, 0.010], rpy_deg: [0, 0, 0]}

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

driver:
  backend: mock
  time_factor: 1.0
