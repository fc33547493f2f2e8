# Pyramid field-of-view sensing (DESIGN 2): 12 one-hot readings per action.
kind: pyramid           # pyramid (DESIGN 2) | region (DESIGN 11, sensing=region)
sides: [1, 2, 4, 8]     # region: square sides (those larger than the grid dropped)
