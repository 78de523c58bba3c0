"""occ_tools: the offline tools built on the pipeline's packages, and nothing the nodes need.

- :mod:`occ_tools.cli`: ``occ-mocap`` (demo, run, eval, devloop, bench-fusion, bench-ik);
- :mod:`occ_tools.synth`: ``occ-synth``, synthetic multi-camera sequences with ground truth;
- :mod:`occ_tools.seq4d`: sequence layouts (INRIA 4D Repository, GrImage frames);
- :mod:`occ_tools.bvh`, :mod:`occ_tools.trc`: motion-capture files (BVH in, TRC in and out);
- :mod:`occ_tools.bagio`, :mod:`occ_tools.replay`: MCAP bags and ``occ-replay`` (convert, info,
  play);
- :mod:`occ_tools.pipeline`: ``occ-mocap run`` (the nodes as processes, the recorder, the
  output files);
- :mod:`occ_tools.evaluate`: ``occ-mocap eval``; :mod:`occ_tools.devloop`: fusion + tracker
  without ROS;
- :mod:`occ_tools.bench`, :mod:`occ_tools.tune`, :mod:`occ_tools.figures`: benchmarks, the
  sensor-model sweep and the README's pictures.

Layering: ``occ_msgs_py`` (the contract) <- ``occ_fusion``, ``skeleton_ik`` <- ``blob_tracker``
<- ``occ_tools``; no module imports from a layer above its own.
"""
