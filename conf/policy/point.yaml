# Point (model §5): exhaustive point sensing at band 0 in boustrophedon order,
# agent j takes every J-th cell starting at j; SBL estimate.
name: point
