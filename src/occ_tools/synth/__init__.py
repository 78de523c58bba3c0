"""Synthetic multi-camera sequences with ground truth (``occ-synth``).

- :mod:`~occ_tools.synth.body`: the volumetric ground-truth body (capsules, ellipsoids) and
  :meth:`Body.contains <occ_tools.synth.body.Body.contains>` to voxelise the true volume.
- :mod:`~occ_tools.synth.rig`: the default ring of cameras around the 3 m x 3 m space.
- :mod:`~occ_tools.synth.scene`: the static textured room with props.
- :mod:`~occ_tools.synth.chair`: a chair under a seated person (``--set chair=true``), in the
  capture frames only.
- :mod:`~occ_tools.synth.procedural_motion`: procedural BVH motions of our own (a walk, a
  seated person).
- :mod:`~occ_tools.synth.render`: the renderer and its effect options and presets.
- :mod:`~occ_tools.synth.generate`: the sequence writer; :mod:`~occ_tools.synth.cli`: the
  command line.
"""
