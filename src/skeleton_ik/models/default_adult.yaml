# occ_mocap skeleton model: a default adult, 1.75 m tall.
#
# Units: metres and radians. Lengths are joint-centre to joint-centre distances from Winter's
# anthropometric segment table (fractions of the standing height H: thigh 0.245 H,
# shank 0.246 H, upper arm 0.186 H, forearm 0.146 H, hip height 0.530 H).
#
# Frames. The root frame sits at the pelvis (mid-point of the hip joint centres): x forward,
# y left, z up, so the identity root rotation is a person standing upright facing world +x.
# Every joint J_i rotates by its angle about `axis` (a unit vector in its PARENT's frame),
# then by the constant `rest_rotation` (a rotation vector, rad), then translates `length` along
# its own first (x) axis (paper eqs. 11-13). `offset` is a fixed translation, in the parent's
# frame, from the parent's end point to this joint's pivot (used where a limb branches off
# the trunk: shoulders, hips). With all angles zero the subject stands upright, arms hanging.
#
# Segment frames: spine/neck/head x up, y left, z backward; arms and legs x along the limb
# (down at rest), y left, z forward. Sign conventions: flexion positive (the limb moves
# forward, the knee bends backward), abduction positive (away from the midline),
# rotation positive = internal rotation, lateral bend positive = towards the left.
#
# The 21 one-degree-of-freedom joints (paper section III-B): spine 3, neck 2, each shoulder 3,
# each elbow 1, each hip 3, each knee 1. Hands and feet are leaves (not modelled).
# `radius` is a hint (m) for the size of the body segment around the bone: the initial size of
# the Gaussian blob the tracker attaches to it. Zero-length joints have no bone and no radius.
# `limits` are each joint's range, rad; `start_limits` (optional, within `limits`, default
# `limits`) the range the tracker's automatic start and a track's first frames keep to. The
# hips reach a dancer's range (hip extension 0.9 rad, abduction 1.3: the CMU 05_16 dance's
# kicks and arabesques); a start in that range finds wrong poses that explain the voxels
# well, so it starts in a walker's (blob_tracker tracker.full_range).

name: default_adult
height_m: 1.75

joints:
  # --- trunk ------------------------------------------------------------------------------
  - name: spine_1                # lumbar flexion (forward bend), pelvis to lower back
    parent: root
    axis: [0, 1, 0]
    rest_rotation: [0, -1.5707963267948966, 0]   # x up, y left, z backward
    length: 0.170
    limits: [-0.50, 1.40]
    radius: 0.130
  - name: spine_2                # lateral bend, lower back to mid back
    parent: spine_1
    axis: [0, 0, 1]
    length: 0.170
    limits: [-0.60, 0.60]
    radius: 0.130
  - name: spine_3                # axial twist, mid back to the base of the neck
    parent: spine_2
    axis: [1, 0, 0]
    length: 0.163
    limits: [-0.70, 0.70]
    radius: 0.140
  - name: neck_flexion           # nod, base of the neck to the base of the skull
    parent: spine_3
    axis: [0, 1, 0]
    length: 0.100
    limits: [-0.90, 1.00]
    radius: 0.050
  - name: neck_lateral           # sideways tilt, base of the skull to the head centre
    parent: neck_flexion
    axis: [0, 0, 1]
    length: 0.110
    limits: [-0.70, 0.70]
    radius: 0.100

  # --- left arm ---------------------------------------------------------------------------
  - name: l_shoulder_flexion
    parent: spine_3
    offset: [-0.020, 0.180, 0]    # from the base of the neck to the left shoulder centre
    axis: [0, -1, 0]
    rest_rotation: [0, 3.141592653589793, 0]     # x down the arm, y left, z forward
    length: 0.0
    limits: [-0.90, 3.00]
  - name: l_shoulder_abduction
    parent: l_shoulder_flexion
    axis: [0, 0, 1]
    length: 0.0
    limits: [-0.50, 2.80]
  - name: l_shoulder_rotation    # humeral rotation; the bone is the upper arm
    parent: l_shoulder_abduction
    axis: [1, 0, 0]
    length: 0.326
    limits: [-1.20, 1.40]
    radius: 0.050
  - name: l_elbow_flexion        # the bone is the forearm, elbow to wrist
    parent: l_shoulder_rotation
    axis: [0, -1, 0]
    length: 0.256
    limits: [0.0, 2.60]
    radius: 0.040

  # --- right arm (mirror of the left: abduction and rotation axes flip) --------------------
  - name: r_shoulder_flexion
    parent: spine_3
    offset: [-0.020, -0.180, 0]
    axis: [0, -1, 0]
    rest_rotation: [0, 3.141592653589793, 0]
    length: 0.0
    limits: [-0.90, 3.00]
  - name: r_shoulder_abduction
    parent: r_shoulder_flexion
    axis: [0, 0, -1]
    length: 0.0
    limits: [-0.50, 2.80]
  - name: r_shoulder_rotation
    parent: r_shoulder_abduction
    axis: [-1, 0, 0]
    length: 0.326
    limits: [-1.20, 1.40]
    radius: 0.050
  - name: r_elbow_flexion
    parent: r_shoulder_rotation
    axis: [0, -1, 0]
    length: 0.256
    limits: [0.0, 2.60]
    radius: 0.040

  # --- left leg ---------------------------------------------------------------------------
  - name: l_hip_flexion
    parent: root
    offset: [0, 0.090, 0]          # from the pelvis centre to the left hip joint centre
    axis: [0, -1, 0]
    rest_rotation: [0, 1.5707963267948966, 0]    # x down the leg, y left, z forward
    length: 0.0
    limits: [-0.90, 2.10]           # a dancer's arabesque (a walker's: start_limits)
    start_limits: [-0.50, 2.10]
  - name: l_hip_abduction
    parent: l_hip_flexion
    axis: [0, 0, 1]
    length: 0.0
    limits: [-0.50, 1.30]           # a dancer's side extension
    start_limits: [-0.50, 0.80]
  - name: l_hip_rotation         # the bone is the thigh, hip to knee
    parent: l_hip_abduction
    axis: [1, 0, 0]
    length: 0.429
    limits: [-0.80, 0.80]
    radius: 0.075
  - name: l_knee_flexion         # the bone is the shank, knee to ankle
    parent: l_hip_rotation
    axis: [0, 1, 0]
    length: 0.431
    limits: [0.0, 2.40]
    radius: 0.050

  # --- right leg --------------------------------------------------------------------------
  - name: r_hip_flexion
    parent: root
    offset: [0, -0.090, 0]
    axis: [0, -1, 0]
    rest_rotation: [0, 1.5707963267948966, 0]
    length: 0.0
    limits: [-0.90, 2.10]           # a dancer's arabesque (a walker's: start_limits)
    start_limits: [-0.50, 2.10]
  - name: r_hip_abduction
    parent: r_hip_flexion
    axis: [0, 0, -1]
    length: 0.0
    limits: [-0.50, 1.30]           # a dancer's side extension
    start_limits: [-0.50, 0.80]
  - name: r_hip_rotation
    parent: r_hip_abduction
    axis: [-1, 0, 0]
    length: 0.429
    limits: [-0.80, 0.80]
    radius: 0.075
  - name: r_knee_flexion
    parent: r_hip_rotation
    axis: [0, 1, 0]
    length: 0.431
    limits: [0.0, 2.40]
    radius: 0.050

# The 15 keypoints (occ_msgs_py.topics.KEYPOINT_NAMES) as points on the skeleton: the end point
# of `joint` (or the root position) plus `offset` (m) in that joint's frame (default zero).
keypoints:
  pelvis: {joint: root}
  neck: {joint: spine_3}
  head: {joint: neck_lateral}
  l_shoulder: {joint: l_shoulder_flexion}
  l_elbow: {joint: l_shoulder_rotation}
  l_wrist: {joint: l_elbow_flexion}
  r_shoulder: {joint: r_shoulder_flexion}
  r_elbow: {joint: r_shoulder_rotation}
  r_wrist: {joint: r_elbow_flexion}
  l_hip: {joint: l_hip_flexion}
  l_knee: {joint: l_hip_rotation}
  l_ankle: {joint: l_knee_flexion}
  r_hip: {joint: r_hip_flexion}
  r_knee: {joint: r_hip_rotation}
  r_ankle: {joint: r_knee_flexion}
