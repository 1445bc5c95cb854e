fusion:
  grid:
    cell_m: 0.011
    half_extent_m: 500
