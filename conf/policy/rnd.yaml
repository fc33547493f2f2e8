# Rnd (model §5): uniform over the valid field-of-view actions; SBL estimate.
name: rnd
