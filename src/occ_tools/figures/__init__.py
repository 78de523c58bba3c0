"""The README's pictures: :mod:`.fusion` (occupancy grids) and :mod:`.tracker` (initialisation)."""
