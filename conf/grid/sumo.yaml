# Social grid of the paper (Future State Prediction): 3 lanes x 49 cells of one vehicle length (~4.5 m), +-108 m.
_target_: datagen.grid.GridSpec
cells: 49          # G, paper
cell_length: 4.5   # m, "one vehicle length", paper
lanes: 3           # left, own, right (Deo & Trivedi 2018)
left_step: 1       # SUMO lane index grows to the left (datagen/road.py)
