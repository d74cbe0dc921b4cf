# Camera pose X_WC: camera frame in the robot base frame (WAIST), metres. Written by calibration.
format: assembly-cell/extrinsics/v1
parent_frame: WAIST
camera_frame: demo_camera
X_WC:
  xyz_m:
  - 0.05029753656165348
  - 0.00012756314906317567
  - 0.44980528778063766
  quaternion_xyzw:
  - 0.6768270322858547
  - -0.6767917788754514
  - 0.20473502289542694
  - -0.20479654980915477
  rpy_rad:
  - -2.554011302172148
  - 6.884660326322845e-05
  - -1.570723409901437
method: table
stamp: '2026-12-13T01:41:41+00:00'
residuals:
  rms_px: 0.123040876634449
  n_views: 3.0
  max_translation_mm: 0.016673247398562192
  max_rotation_deg: 0.0031223695729240566
