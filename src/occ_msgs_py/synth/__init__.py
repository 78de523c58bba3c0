"""Synthetic multi-camera sequences with ground truth (``occ-synth``).

- :mod:`~occ_msgs_py.synth.body`: the volumetric ground-truth body (capsules, ellipsoids) and
  :meth:`Body.contains <occ_msgs_py.synth.body.Body.contains>` to voxelise the true volume.
- :mod:`~occ_msgs_py.synth.rig`: the default ring of cameras around the 3 m x 3 m space.
- :mod:`~occ_msgs_py.synth.scene`: the static textured room with props.
- :mod:`~occ_msgs_py.synth.render`: the renderer and its effect options and presets.
- :mod:`~occ_msgs_py.synth.generate`: the sequence writer; :mod:`~occ_msgs_py.synth.cli`: the
  command line.
"""
