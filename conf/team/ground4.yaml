# @package _global_
# Four ground robots (model §13): the one-kind team the mixed guts4 is timed against.
J: 4                    # J follows the team
team:
  kind: ground4
  agents: [ground, ground, ground, ground]
  scales: [1.0, 1.0, 1.0, 1.0]
  speeds: [1.0, 1.0, 1.0, 1.0]
  aerial_range: null
