# Parameters of the occ_mocap nodes (ROS 2 params file: ros2 run ... --ros-args --params-file).
# Units: metres, seconds. Doubles must be written with a decimal point (1.0, not 1): ROS
# parameters are typed, and an integer given for a double is refused at start-up.

# occ-fusion: the Bayesian occupancy grid (occ_fusion/node.py; meanings in occ_fusion/params.py).
occ_fusion:
  ros__parameters:
    # One image topic per camera; the namespace names the camera (/cam3/image_raw is cam3).
    image_topics: [cam0/image_raw, cam1/image_raw, cam2/image_raw, cam3/image_raw,
                   cam4/image_raw, cam5/image_raw, cam6/image_raw, cam7/image_raw]
    # The three lists below default to the topic beside each image topic; leave them out of
    # this file to keep that default when image_topics changes.
    camera_info_topics: [cam0/camera_info, cam1/camera_info, cam2/camera_info,
                         cam3/camera_info, cam4/camera_info, cam5/camera_info,
                         cam6/camera_info, cam7/camera_info]
    background_topics: [cam0/background/image_raw, cam1/background/image_raw,
                        cam2/background/image_raw, cam3/background/image_raw,
                        cam4/background/image_raw, cam5/background/image_raw,
                        cam6/background/image_raw, cam7/background/image_raw]
    silhouette_topics: [cam0/silhouette, cam1/silhouette, cam2/silhouette, cam3/silhouette,
                        cam4/silhouette, cam5/silhouette, cam6/silhouette, cam7/silhouette]
    input_mode: images             # images (against a background model) or silhouettes (mono8)
    image_transport: raw           # raw (sensor_msgs/Image) or compressed (CompressedImage jpeg/png on <topic>/compressed)
    reliable_images: false         # true for offline runs (occ-replay play --reliable): no drops
    background_frames: 20          # empty-scene frames learned per camera
    background_sigma_floor: [4.0, 3.0, 3.0]  # floor of the background sigma, Y U V (8-bit)
    background_file: ''            # '' = learn; 'bg/{name}.npz' or a directory of <name>.npz
    background_save_dir: ''        # '' = do not save the learned models
    rig_file: ''                   # '' = cameras from CameraInfo (extrinsics in P)
    props_file: ''                 # '' = none; a chair, a stool: boxes in world m (occ_fusion.props)
    # follow: the capture volume (floor to follow_height, seen by follow_min_cameras cameras),
    # voxel_size voxels only in a box that follows the person; fixed: the box grid_min..grid_max.
    grid_mode: follow
    grid_min: [-1.0, -1.0, 0.0]    # grid_mode fixed: grid box, world frame (m)
    grid_max: [1.0, 1.0, 2.0]
    voxel_size: 0.02               # m (fixed: 100 x 100 x 100 voxels)
    coarse_factor: 2               # voxels per coarse cell edge (4 cm); 1 = every voxel, exact
    refine_threshold: 0.5          # coarse probability from which a cell gets fine voxels
    follow_box_size: [2.0, 2.0]    # m, x and y of the box (it spans the volume height)
    follow_height: 2.2             # m, top of the capture volume
    follow_min_cameras: 0          # cameras that must see a cell of the volume; 0 = all
    follow_search_period: 5        # frames between searches of the whole volume (8 cm cells)
    follow_min_voxels: 200         # voxels above publish_threshold: the box holds a person
    follow_step: 0.1               # m the person moves before the box is recentred on them
    sync_slop: 0.0                 # s; 0 = exact stamps (our bags), else below half a frame
    sync_queue_size: 10            # images kept per camera while waiting for the others
    skip_stale: true               # live: fuse the newest set, count the skipped; false: every set (paced, lossless)
    work_queue_size: 1             # sets waiting for the fusion thread
    pace_topic: ''                 # joint_states: fuse only as fast as the tracker answers ('' = every newest set)
    pace_window: 2                 # fused sets that may wait for the tracker's answer
    pace_timeout: 1.0              # s of wall time before the fusion goes on without an answer
    camera_timeout: 1.0            # s of stamp and wall time before a silent camera is fused without
    min_cameras: 0                 # fuse a frame set only with this many cameras; 0 = half, rounded up
    watch_calibration: false       # keep camera_info subscriptions after calibrating, to warn on a change
    start_grace: 10.0              # s of capture images before a camera without camera_info/background is left out
    warm_start: true               # fuse a toy scene at start: kernels loaded before the first frame set
    publish_threshold: 0.5         # /occupancy/points holds the voxels above this
    publish_grid: true             # /occupancy/grid (grid_mode fixed): every voxel, 4 bytes each
    publish_tf: true               # /tf_static: the cameras' optical frames in world (needs tf2_msgs)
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
# blob_tracker/params.py and blob_tracker/tracker_params.py; the measurements behind the
# defaults in docs/tracker_parameters.md).
blob_tracker:
  ros__parameters:
    input_topic: occupancy/points  # PointCloud2 x, y, z (+ probability) of occupied voxels
    cameras_topic: occupancy/cameras  # the fused cameras (rig YAML, latched): the arm check's silhouettes
    input_reliable: true           # reliable (offline: no drop); false = best effort (live)
    queue_depth: 10                # subscription queue (messages)
    skip_stale: true               # live: track the newest cloud, count the skipped; false: every cloud (paced, lossless)
    work_queue_size: 1             # clouds waiting for the tracker thread
    min_probability: 0.0           # drop voxels below this before tracking (0 = keep all)
    min_cameras: 2                 # refuse a grid no voxel of which this many fused cameras see
    warm_start: true               # track a synthetic person at start: kernels loaded before the first frame
    model_file: ''                 # '' = default adult skeleton (skeleton_ik)
    pose_file: ''                  # '' = automatic initialisation; else a saved pose (paper (a))
    blob_file: ''                  # blobs + subject bone lengths saved with the pose
    frame_id: world                # frame of the outputs when the input has none
    publish_tf: true               # /tf: the subject's links in world per posed frame (needs tf2_msgs)
    publish_markers: true          # /skeleton/markers: bones, joints, blob ellipsoids
    marker_sigma: 2.0              # ellipsoid semi-axes in standard deviations
    bone_width: 0.02               # m
    joint_diameter: 0.04           # m
    tracker:                       # the algorithm (blob_tracker.tracker_params.TrackerParams)
      method: default              # default, or paper: the paper's choices, none of the additions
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
      arm_silhouette_weight: 3.0   # the check also counts the silhouette pixels an arm explains (0: off)
      probe_repeats: 2             # limb probes: also fit from each arm's runner-up, compare after this many repeats (0: off)
      probe_legs: false            # limb probes: also from each leg with its knee straight (1.3x the tracker time)
      probe_crossed_legs: true     # limb probes: where both hips adduct past 0.35 rad, also from both uncrossed
      full_range: true             # after a start's first 10 frames the hips may reach a dancer's range (the model's limits)
      motion_model: true           # damped constant-velocity prediction
      motion_damping: 1.0          # share of the last velocity carried over
      motion_angles: false         # predict the root translation alone (true: the angles too)
      pose_filter: true            # publish the alpha-beta filtered pose (blob_tracker.smoothing)
      filter_space: keypoints      # filter the keypoints, the fit moved onto them (joints: each angle, the previous version)
      filter_alpha: 0.8            # pose filter position gain (1: the fit itself)
      filter_beta: 0.4             # pose filter velocity gain per frame
      lost_threshold: 0.9          # fit quality below this is a bad frame
      lost_frames: 2               # bad frames in a row = lost, re-initialise
      quality_floor_m: 0.1         # m above the floor the fit quality ignores (shadows)
      calibration_frames: 10       # frames measuring arm and thigh lengths after a start
      calibration_shoulders: false # also measure the shoulder centres on the hull
      calibration_shoulder_axes: true  # also move the shoulders' height and depth to the arm blob axes
      calibration_elbows: true     # also split the arm where the blob axes meet at the elbow
      calibration_shanks: true     # also measure the shanks where a foot stands on the floor
      calibration_spread: true     # the arm search one scale per frame (false: on one frame)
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
