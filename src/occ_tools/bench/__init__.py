"""Benchmarks: ``occ-mocap bench-fusion`` (:mod:`.fusion`), ``occ-mocap bench-ik`` (:mod:`.ik`)."""
