"""Kinematic skeleton, forward kinematics and CCD inverse kinematics (paper section III-B/C).

Modules: :mod:`skeleton_ik.model` (the YAML skeleton model, ``load_model``),
:mod:`skeleton_ik.pose` (``Pose``, pose files), :mod:`skeleton_ik.fk` (forward kinematics,
single and batched), :mod:`skeleton_ik.ccd` (``CCDSolver``), :mod:`occ_tools.bench.ik`
(``occ-mocap bench-ik``). Pure numpy and numba; nothing here imports rclpy.
"""
