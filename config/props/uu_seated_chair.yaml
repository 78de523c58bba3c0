# The Utrecht recording's chair (../shared/data/uu-seated) as props for the fusion
# (occ_fusion.props; world frame of the imported rig, metres). Measured by hand: boxes drawn over
# the four cameras' images with `occ-mocap overlay OUT BAG --frame 150 --props FILE` and moved
# until they covered the chair (three tries); the seat is one block from the floor to its top.
# Use: occ-mocap run bags/uu_seated --out OUT --params config/uu_seated.yaml \
#        --props config/props/uu_seated_chair.yaml
props:
- name: seat
  centre_m: [0.37, 0.15, 0.29]
  size_m: [0.45, 0.50, 0.58]
  yaw_rad: 0.0
- name: back_rest
  centre_m: [0.37, 0.42, 0.85]
  size_m: [0.45, 0.04, 0.54]
  yaw_rad: 0.0
