# Social grid of the reference NGSIM preprocessing (Deo & Trivedi 2018): 3 lanes x 13 cells of 15 ft, +-90 ft.
_target_: datagen.grid.GridSpec
cells: 13
cell_length: 15.0  # ft
lanes: 3
left_step: -1      # NGSIM lane ids grow to the right
