"""occ_msgs_py: the interface contract of the occupancy-grid motion-capture pipeline.

Topic names, frame ids and message conventions (:mod:`occ_msgs_py.topics`), the camera model and
its readers (:mod:`occ_msgs_py.camera`, :mod:`occ_msgs_py.rig`), numpy <-> message conversions
(:mod:`occ_msgs_py.conversions`), and the bag and sequence tools built on them.
"""

__version__ = '0.1.0'
