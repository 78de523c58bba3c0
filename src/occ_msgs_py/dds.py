"""The Fast DDS transport profile that full-size multi-camera images need.

``occ-mocap run`` starts every process with it; for live use, write it to a file and point
``FASTRTPS_DEFAULT_PROFILES_FILE`` at it before starting the nodes and the player::

    python -m occ_msgs_py.dds /tmp/occ_fastdds.xml
    export FASTRTPS_DEFAULT_PROFILES_FILE=/tmp/occ_fastdds.xml
"""

from __future__ import annotations

import sys
from pathlib import Path

from occ_msgs_py.fileio import write_text_atomic

#: Fast DDS profile for our processes: a shared-memory transport whose segment holds a whole
#: frame set. The fusion node reads images best effort; with Fast DDS's default 512 KB segment a
#: 780x582 RGB image (1.4 MB) goes out as UDP fragments, and a burst of eight of them overflows
#: the socket buffer: images are lost and their frames never fused. A 64 MB segment keeps every
#: same-host sample in shared memory (measured: 0 of 80 images lost, against most frames lost
#: with the default transports). UDP stays for discovery.
FASTDDS_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>occ_mocap_shm</transport_id>
      <type>SHM</type>
      <segment_size>67108864</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>occ_mocap_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="occ_mocap_offline" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>occ_mocap_shm</transport_id>
        <transport_id>occ_mocap_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""
PROFILE_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'


def write_profile(path) -> Path:
    """Write :data:`FASTDDS_PROFILE` to ``path`` (atomically) and return the path."""
    return write_text_atomic(path, FASTDDS_PROFILE)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print('usage: python -m occ_msgs_py.dds PROFILE.xml', file=sys.stderr)
        return 2
    print(f'export {PROFILE_ENV}={write_profile(argv[0]).resolve()}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
