# The demo cell with the parts listed peg first (A = peg, X_AB inverted): every candidate with the peg as
# the base fails, so the planner has to fall back to the block as the base (issue 4). Keep in sync with demo_cell.yaml.
# The bundled demo cell: a Nextage Open, a table in front of it, and two parts in the spirit of the paper's Fig. 2.
# Frames: W = WAIST (x forward, y left, z up); lengths in m, angles in deg unless a key says otherwise.
cell_id: demo_peg_first

robot:
  urdf: nextage_open.urdf
  arms:
    right: {joints: [RARM_JOINT0, RARM_JOINT1, RARM_JOINT2, RARM_JOINT3, RARM_JOINT4, RARM_JOINT5], tip_link: RARM_JOINT5_Link}
    left: {joints: [LARM_JOINT0, LARM_JOINT1, LARM_JOINT2, LARM_JOINT3, LARM_JOINT4, LARM_JOINT5], tip_link: LARM_JOINT5_Link}
  torso_joint: CHEST_JOINT0
  free_torso: false
  # goInitial pose of the Nextage: forearms level, hands pointing down
  rest_pose_deg: {RARM_JOINT0: -0.6, RARM_JOINT1: 0, RARM_JOINT2: -100, RARM_JOINT3: 15.2, RARM_JOINT4: 9.4, RARM_JOINT5: 3.2,
                  LARM_JOINT0: 0.6, LARM_JOINT1: 0, LARM_JOINT2: -100, LARM_JOINT3: -15.2, LARM_JOINT4: 9.4, LARM_JOINT5: -3.2}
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
  peg:                     # A here (B in demo_cell.yaml): 60 x 40 x 20 mm cap on a 24 x 24 x 25 mm peg, lying on its side
    mesh: parts/peg.stl
    units: mm
    density_kg_m3: 1200
    initial_pose: {xyz_m: [0.42, 0.22, -0.12], rpy_deg: [14.3239, -90, 0]}   # needs a regrasp
  block:                   # B here (A in demo_cell.yaml): 90 x 70 x 50 mm block with a 28 x 28 mm pocket, 30 mm deep
    mesh: parts/block.stl
    units: mm
    density_kg_m3: 1200
    initial_pose: {xyz_m: [0.40, -0.25, -0.15], rpy_deg: [0, 0, 20.0535]}

assembly:
  position_xy_m: [0.45, 0.0]
  retract_distance_m: 0.05
  relative_pose: {xyz_m: [0.0, 0.0, -0.025], rpy_deg: [0, 0, 0]}  # X_AB of the demo inverted: block in the peg's frame
  teach_file: teach_peg_first.yaml   # not the demo's teach.yaml: that one is the block-first X_AB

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

driver:
  backend: mock
  time_factor: 1.0
