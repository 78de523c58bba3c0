# Parameters for the Utrecht recording ../shared/data/uu-seated (4 cameras, 644x486, a person
# in a horse mask sitting on a chair), an example of a params file for a rig of one's own:
#   occ-replay convert ../shared/data/uu-seated bags/uu_seated
#   occ-replay rig-info ../shared/data/uu-seated        # where the cameras look together
#   occ-mocap run bags/uu_seated --out bags/uu_seated_out --params config/uu_seated.yaml
# What differs from config/occ_mocap.yaml (every other value is its default):
# - four image topics (/cam0..3: rig-import and convert name the cameras in camN order);
# - the grid box: the cameras' axes meet near (0.39, -1.10, 1.46) m (rig-info), and a fusion of
#   the whole room at 4 cm finds the person and chair within x -0.18..0.74, y -0.80..0.56,
#   z 0..1.82 m in every frame, so the box is that with a margin of about 0.3 m (less above the
#   head): 1.6 x 2.0 x 2.0 m, 800 k voxels at 2 cm;
#   grid_mode fixed: the person stays on the chair (with the following grid, the default, the
#   seated start folds the knees up above the hips: README, Measured figures);
# - tracker.lost_threshold 0.5 instead of 0.9: the chair is occupied too and no blob is meant to
#   explain it; the fit quality was 0.68-0.83 (median 0.78) with the standing start, where 0.9
#   made every frame "bad", and is 0.90-0.94 with the seated start (its 2.41 m subject, the horse
#   mask taken for head, explains more of the chair), just at 0.9; with 0.5 it starts once and
#   keeps tracking, 426 of 426 frames. Measured with occ-mocap run + occ-mocap consistency
#   (README, Measured figures).
#
# ROS 2 params file: ros2 run ... --ros-args --params-file.
# Units: metres, seconds. Doubles must be written with a decimal point (1.0, not 1): ROS
# parameters are typed, and an integer given for a double is refused at start-up.

# occ-fusion: the Bayesian occupancy grid (occ_fusion/node.py; meanings in occ_fusion/params.py).
occ_fusion:
  ros__parameters:
    # One image topic per camera; the namespace names the camera (/cam3/image_raw is cam3).
    image_topics: [/cam0/image_raw, /cam1/image_raw, /cam2/image_raw, /cam3/image_raw]
    # camera_info, background and silhouette topics: the defaults beside each image topic.
    input_mode: images             # images (against a background model) or silhouettes (mono8)
    reliable_images: false         # true for offline runs (occ-replay play --reliable): no drops
    background_frames: 20          # empty-scene frames learned per camera
    background_sigma_floor: [4.0, 3.0, 3.0]  # floor of the background sigma, Y U V (8-bit)
    background_file: ''            # '' = learn; 'bg/{name}.npz' or a directory of <name>.npz
    background_save_dir: ''        # '' = do not save the learned models
    rig_file: ''                   # '' = cameras from CameraInfo (extrinsics in P)
    grid_mode: fixed               # the box below: the person stays on the chair
    grid_min: [-0.5, -1.1, 0.0]    # grid box, world frame (m): the chair and the person
    grid_max: [1.1, 0.9, 2.0]
    voxel_size: 0.02               # m: 80 x 100 x 100 voxels
    sync_slop: 0.0                 # s; 0 = exact stamps (our bags), else below half a frame
    sync_queue_size: 10            # images kept per camera while waiting for the others
    camera_timeout: 1.0            # s of stamp time before a silent camera is fused without
    publish_threshold: 0.5         # /occupancy/points holds the voxels above this
    publish_grid: true             # /occupancy/grid: every voxel, 4 bytes each
    fusion:                        # sensor model, eqs. 1-8 (occ_fusion.fusion.FusionParams)
      # Defaults chosen by the sweep of python -m occ_tools.tune (4-8 cameras, clean and hard).
      P_D: 0.995                   # detection probability (eq. 5)
      P_FA: 0.5                    # false-alarm probability (eq. 6)
      p_S: 0.99                    # p(S=1): a window pixel samples the voxel (eqs. 3-4)
      p_R: 0.05                    # p(R=1): another object causes the detection (eq. 4)
      k: 1                         # k x k pixel window of Algorithm 1 (odd)
      prior: 0.2                   # voxel prior p(G=1) (eq. 1)
      # Beyond the paper: below shadow_height (m) the background may be darker/brighter by a
      # factor in [shadow_alpha_min, shadow_alpha_max] (cast shadows); 0.0 = eq. 8 everywhere.
      shadow_height: 0.14
      shadow_alpha_min: 0.5
      shadow_alpha_max: 1.1

# blob-tracker: Gaussian blobs + CCD skeleton tracking (blob_tracker/node.py; meanings in
# blob_tracker/params.py and blob_tracker/tracker.py TrackerParams).
blob_tracker:
  ros__parameters:
    input_topic: /occupancy/points # PointCloud2 x, y, z (+ probability) of occupied voxels
    input_reliable: true           # reliable (offline: no drop); false = best effort (live)
    queue_depth: 10                # subscription queue (messages)
    min_probability: 0.0           # drop voxels below this before tracking (0 = keep all)
    model_file: ''                 # '' = default adult skeleton (skeleton_ik)
    pose_file: ''                  # '' = automatic initialisation; else a saved pose (paper (a))
    blob_file: ''                  # blobs + subject bone lengths saved with the pose
    frame_id: world                # frame of the outputs when the input has none
    publish_markers: true          # /skeleton/markers: bones, joints, blob ellipsoids
    marker_sigma: 2.0              # ellipsoid semi-axes in standard deviations
    bone_width: 0.02               # m
    joint_diameter: 0.04           # m
    tracker:                       # the algorithm (blob_tracker.tracker.TrackerParams)
      e_step: soft                 # mahalanobis (the paper), hard or soft
      em_iterations: 3             # EM iterations per repeat
      repeats: 4                   # steps ii-iv per frame
      eta: 0.3                     # CCD attenuation (eq. 15)
      ccd_iterations: 60           # CCD sweeps per solve, at most
      ccd_restarts: 3              # seeded random restarts of a stalled CCD solve
      ccd_seed: 0                  # their seed: the same seed, the same output
      ccd_residual_power: 2.0      # CCD minimises the goals' power mean (0: the worst goal)
      ccd_spine_stiffness: 1.0     # pull of the spine toward upright in tracked frames (0: none)
      min_voxels: 15               # a blob with fewer keeps its previous estimate
      min_sigma_m: 0.012           # m, smallest blob axis
      gate: 3.5                    # Mahalanobis outlier gate (EM and fit quality)
      occupancy_threshold: 0.5     # ignore voxels below this probability
      voxel_size_m: 0.02           # m: keep equal to occ_fusion voxel_size
      crop_margin_m: 0.3           # m around the predicted skeleton
      em_cell_m: 0.04              # m, EM on voxels merged into cells of this edge (0: all)
      max_sigma_scale: 1.5         # blob axes bounded by this multiple of their size (0: free)
      goal_min_axis_ratio: 1.3     # Algorithm 2 uses a blob's main axis above this ratio
      goal_along_gain: 0.5         # share of the along-bone error corrected (Algorithm 2)
      goal_tol_m: 0.001            # m, Algorithm 2 convergence
      goal_iterations: 10          # Algorithm 2 iterations, at most
      end_goal_weight: 0.5         # weight of the wrist goals from the hand blobs (0: none)
      arm_hypotheses: true         # per-arm check against stock arm poses every frame
      arm_trunk_clearance_m: 0.08  # the check keeps no forearm this near the trunk's axis (0: off)
      probe_repeats: 2             # limb probes: also fit from each arm's runner-up, compare after this many repeats (0: off)
      probe_legs: false            # limb probes: also from each leg with its knee straight (1.3x the tracker time)
      full_range: true             # after a start's first 10 frames the hips may reach a dancer's range (the model's limits)
      motion_model: true           # damped constant-velocity prediction
      motion_damping: 1.0          # share of the last velocity carried over
      motion_angles: false         # predict the root translation alone (true: the angles too)
      lost_threshold: 0.5          # fit quality below this is a bad frame (0.9 default)
      lost_frames: 2               # bad frames in a row = lost, re-initialise
      quality_floor_m: 0.1         # m above the floor the fit quality ignores (shadows)
      calibration_frames: 10       # frames measuring arm and thigh lengths after a start
      calibration_elbows: true     # also split the arm where the blob axes meet at the elbow
      calibration_shanks: true     # also measure the shanks where a foot stands on the floor
      calibration_spread: false    # offline: the arm search on one frame (default true: live)
      init_repeats: 30             # steps ii-iv on the initialisation frame
      min_person_height_m: 0.8     # m, smaller clusters are not a person
      cluster_cell_m: 0.04         # m, connectivity cell for finding the person
      estimate_blob_sizes: true    # measure blob axes at initialisation
      init_facings: true           # automatic start also tries three quarter turns
      init_raised_arms: true       # automatic start also tries raised-arm poses
      init_ankle_goal_weight: 1.5  # automatic start: ankles above the feet on the floor (0: off)
      init_swap_legs: true         # automatic start also tries the legs exchanged
      init_seated: true            # automatic start also tries a seated pose (feet on the floor)
      pelvis_keypoint_height: 0.07 # pelvis keypoint above the hip line, share of height
      pelvis_keypoint_back: 0.02   # pelvis keypoint behind the hip line, share of height
