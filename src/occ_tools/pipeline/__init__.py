"""``occ-mocap run``: the nodes as processes, the output recorder and the files it writes."""
